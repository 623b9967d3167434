# The paper's world. An environment id fixes the map layout and the hidden spawn model P.
id: 0                  # training environment (the paper trains on ids 0..19)
train_ids: null        # {start, count}: train on ids start..start+count-1 instead of `id` (row b's k-th episode
                       # plays id start + (b + k * batch_size) % count; +experiment=generalist)
batch_size: 64         # parallel episodes per env step
budget: 10             # goals per episode
mask_visited: true     # never offer an already visited pose again
fresh_layouts: false   # false: the id's fixed layout, targets re-spawned each episode (paper)
ontology: paper        # conf/ontology/<name>.yaml, or a path to a YAML file
start_pose: null       # null: travel counts from the first goal; random; or a pose node index
travel_cost: 0.0       # reward -= travel_cost * geodesic length of each move (0: the paper's reward)
history: false         # true: observe per-node history features (visited, checked, distance; keys_rl/envs/history.py),
                       # read by a network with model.history=true
history_distance: false  # with history: fill the distance column (distance from the current pose; tracks paths)
history_window: null   # with history_distance: only the poses closer than this many hops, as nearness 1 - d/window
                       # (null: every pose, distance over the row's largest)
cache_dir: ~/.cache/keys_rl/layouts  # generated layouts and spawn models of the ids, saved once, read by later jobs
                       # (keys_rl/envs/cache.py: keyed by ids, world, ontology and generator code); null: no files
unseen_ids:            # held-out environments for eval.env_set=unseen_env|unseen_classes
  start: 1000
  count: 100           # 100 maps x 10 targets = the paper's 1000 episodes per agent
world:
  num_poses: 1000
  room_stay_prob: 0.95
  landmarks_min: 100
  landmarks_max: 500
  visibility_prob: 0.5
  max_visibility: 16
  edges_per_landmark: 4
  spawn_low: 0.1
  spawn_high: 0.9
  instance_stays: 0.8  # a landmark of the target's own class (a known instance: a real map's cup) still holds it with
                       # this probability (assumed; 0: no evidence). The paper's world has none (keys_rl/world/spawn.py)
  sightings: 0         # stale sightings per generated map: landmarks of a training target class (keys_rl/world/sightings.py)
