"""How many distinct node embeddings a paper map has: what ``model.dedup_nodes=true`` shares.

Run by hand:

    python benchmarks/distinct_nodes.py             # envs 0-4
    python benchmarks/distinct_nodes.py --envs 0 7

For each env id it builds the training env's fixed map and, with the network's own code
(:meth:`~keys_rl.nn.FastGCNPolicyNet.word_class_weights`, then
:func:`~keys_rl.nn.shared_maps.distinct_rows`), prints the pose nodes, those that see no
landmark, and the distinct rows among the poses: the rows the MLP runs on per (map, target)
with the option, against one per pose without it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, nargs="*", default=[0, 1, 2, 3, 4])
    args = ap.parse_args(argv)
    from throughput import compose

    from keys_rl import keys as K
    from keys_rl.envs.make import make_env
    from keys_rl.nn import build_actor, policy_net
    from keys_rl.nn.shared_maps import distinct_rows

    for env_id in args.envs:
        cfg = compose([f"env.id={env_id}"])
        env = make_env(cfg.env, "train", batch_size=1, seed=0)
        td = env.reset()
        net = policy_net(build_actor(cfg.model, cfg.vocab, env.ontology))
        poses = td[K.POSE_MASK][0].nonzero().squeeze(-1)  # flat node ids of the batch's one map
        weight = net.word_class_weights(td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK], poses)[0]
        blank = int((weight == 0).all(1).sum())
        print(f"env {env_id}: {poses.numel()} poses, {blank} see no landmark, "
              f"{distinct_rows(weight)[0].numel()} distinct embeddings")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
