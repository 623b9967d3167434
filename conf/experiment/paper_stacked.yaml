# @package _global_
# The paper grid (+experiment=paper) with 10 agents per process: one job per environment and
# variant trains seeds 0..9 together as one stacked model (agents=10, keys_rl/envs/stack.py), 60 jobs
# instead of 600. Every agent ends exactly as its single run would (tests/test_agents.py) and gets
# its own run directory, <job>/agent<k>_env<id>_seed<k>, which keys_rl.report reads like any run.
#
#   python -m keys_rl.train -m +experiment=paper_stacked hydra/launcher=joblib
#   python -m keys_rl.report outputs/sweeps/paper_stacked
defaults:
  - paper
  - _self_

agents: 10                # seeds seed, seed+1, ..., seed+9

hydra:
  sweep:
    dir: outputs/sweeps/paper_stacked
    subdir: ${layouts}/${variant}/env${env.id}_agents${agents}
  sweeper:
    params:
      seed: 0
