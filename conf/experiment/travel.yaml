# @package _global_
# Path-aware search, beyond the paper (its future work: "reward the shortest path length"). Every episode
# starts at a random pose, every move costs travel_cost per hop of the geodesic path, and the policy
# observes its history with the distance of the poses near the current one (keys_rl/envs/history.py), so it can trade
# the chance of finding the target against the walk. Evaluated with SPL beside the exact oracle (greedy on
# probability, far walks) and oracle_travel (greedy on probability per distance, keys_rl/baselines/paths.py).
# docs/travel.md measures it (3 seeds x 80,000 episodes: SPL 0.56 vs the exact oracle 0.22, success 0.971;
# at 40,000 episodes success was 0.945).
#
#   python -m keys_rl.train +experiment=travel seed=0
env:
  start_pose: random
  travel_cost: 0.002    # a walk of 500 hops (the exact oracle walks ~450) costs as much as the success reward
  history: true
  history_distance: true
  history_window: 100   # the distance column only within 100 hops (nearness 1 - d/100): the fast history shortcut applies
model:
  history: true
train:
  episodes: 80000       # twice the paper's budget: at 40,000 success was 0.945, below the 0.95 bar (docs/travel.md)
eval:
  baselines: [oracle, oracle_travel]
