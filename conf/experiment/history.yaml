# @package _global_
# The paper's run with history-aware observations (keys_rl/envs/history.py): the env observes per node
# "visited pose" and "landmark checked" (seen from a visited pose, so ruled out), the network reads them
# beside the word vectors and runs every step (no once-per-episode logits). docs/history.md measures it.
#
#   python -m keys_rl.train +experiment=history seed=0 "eval.env_sets=[train,unseen_env,unseen_classes]"
env:
  history: true
model:
  history: true
