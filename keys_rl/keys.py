"""Every TensorDict key used by keys_rl, defined once.

Environment observations are dense, padded tensors (batch size ``[B]``, ``N`` node
slots = pose nodes first, then landmark slots; ``E`` edge slots):

=================  ============  ==========================================================
key                shape         meaning
=================  ============  ==========================================================
``node_class``     [B, N] int64  class id of each node (row of the ontology's class table);
                                 0 (``"<pose>"``) for pose nodes and padding
``node_mask``      [B, N] bool   the slot holds a node
``pose_mask``      [B, N] bool   the node is a pose node
``edge_index``     [B, 2, E]     undirected edges, each stored once (padding points at 0)
``edge_mask``      [B, E] bool   the edge slot holds an edge
``target``         [B] int64     class id of the episode's target object
``action_mask``    [B, N] bool   poses that may be chosen (landmarks and, by default,
                                 visited poses are masked); never all False
``goal_count``     [B, 1] int64  goals already chosen in this episode (not ``step_count``:
                                 TorchRL's ``StepCounter`` owns that name)
``map_id``         [B] int64     which map the row shows: rows with the same id hold the same
                                 map (the row of ``env.map_bank`` for fixed maps, a new id for
                                 every fresh layout); compact observations (``compact=True``)
                                 hold it instead of the five map entries
``oracle_prob``    [B, N] float  privileged (``privileged=True`` only): exact posterior
                                 probability that the pose sees the target
``oracle_paper``   [B, N] float  privileged: probability of the single most likely
                                 landmark seen from the pose (the paper's wording)
``oracle_static``  [B, N] float  privileged: ``oracle_prob`` of the episode's first step,
                                 kept for the whole episode (no posterior update)
``oracle_blind``   [B, N] float  privileged: posterior that the pose sees the episode's
                                 target for a searcher that knows ``P`` but not the target
                                 (:func:`keys_rl.world.search.blind_scores`)
``current_pose``   [B] int64     path tracking (``track_path=True``) only: the pose the
                                 robot is at (its last goal, or the start pose); -1
                                 before the first goal when there is no start pose
``distance``       [B, 1] float  path tracking only: geodesic length travelled by the
                                 last step (0 after a reset)
=================  ============  ==========================================================

Layouts (:func:`keys_rl.world.generate_layouts`, :meth:`keys_rl.world.maps.SemanticMap.to_layout`)
may also carry, beside the five map keys above:

=================  ============  ==========================================================
``room``           [B, P] int64  room type of each pose (generator maps only)
``edge_length``    [B, E] float  length of each pose–pose edge (1.0 on hop-metric maps);
                                 0 on visibility edges and padding (loaded maps only)
=================  ============  ==========================================================
"""

NODE_CLASS = "node_class"
NODE_MASK = "node_mask"
POSE_MASK = "pose_mask"
EDGE_INDEX = "edge_index"
EDGE_MASK = "edge_mask"
TARGET = "target"
ACTION_MASK = "action_mask"
GOAL_COUNT = "goal_count"
ORACLE_PROB = "oracle_prob"
ORACLE_PAPER = "oracle_paper"
ROOM = "room"
EDGE_LENGTH = "edge_length"
CURRENT_POSE = "current_pose"
DISTANCE = "distance"
ORACLE_STATIC = "oracle_static"
ORACLE_BLIND = "oracle_blind"
MAP_ID = "map_id"

ACTION = "action"
LOGITS = "logits"
SAMPLE_LOG_PROB = "action_log_prob"
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"

#: observation keys a policy may read (no privileged information)
POLICY_KEYS = (NODE_CLASS, NODE_MASK, POSE_MASK, EDGE_INDEX, EDGE_MASK, MAP_ID, TARGET, ACTION_MASK)
#: the observation entries a map's geometry is read from: which nodes are poses, and the edges
GEOMETRY_KEYS = (POSE_MASK, EDGE_INDEX, EDGE_MASK)
#: privileged keys, written only by ``SemanticMapEnv(privileged=True)`` for the oracles
PRIVILEGED_KEYS = (ORACLE_PROB, ORACLE_PAPER, ORACLE_STATIC, ORACLE_BLIND)

#: proxy pre-training labels ``[B, N]`` bool: the pose sees an instance of the query class
PROXY_LABEL = "proxy_label"
#: proxy pre-training weights ``[B, N]`` float (optional): how many poses each scored pose stands for (0: not scored)
PROXY_WEIGHT = "proxy_weight"

#: TorchRL's entries that mark trajectories: ``InitTracker``'s first-step flag, a collector's trajectory ids
IS_INIT = "is_init"
TRAJ_IDS = ("collector", "traj_ids")
#: ``[B, N, 3]`` float (:class:`keys_rl.envs.history.HistoryFeatures`, ``env.history=true``): per node, visited pose,
#: landmark checked (seen from a visited pose), normalised distance from the current pose (or, with
#: ``env.history_window``, the nearness of the poses within that window, 0 elsewhere)
HISTORY = "history"
#: actor-critic entries (TorchRL's default names, read and written by its value estimators and losses): the critic's
#: ``[B, 1]`` state value
STATE_VALUE = "state_value"
