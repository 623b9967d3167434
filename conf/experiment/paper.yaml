# @package _global_
# The paper's experiment grid: 20 environments (hidden spawn models P and layouts) x 10 seeds
# x 3 agent variants (no pre-training / pre-training / target-blind) = 600 agents, each trained
# for 50,000 episodes and evaluated on 1000 episodes of each evaluation set, with the random and
# both oracle baselines on exactly the same episodes.
#
#   python -m keys_rl.train -m +experiment=paper hydra/launcher=joblib         # this machine, 1 thread per job
#   python -m keys_rl.train -m +experiment=paper hydra/launcher=slurm          # SLURM (conf/hydra/launcher/slurm.yaml)
#   python -m keys_rl.train -m +experiment=paper layouts=fresh                 # fresh-layout training regime
#   python -m keys_rl.train -m +experiment=paper variant=scratch,pretrained    # the paper's two columns only
#   python -m keys_rl.report outputs/sweeps/paper                              # Table 1, Table 2, figures
#
# Re-running the same command continues the sweep: runs whose metrics.json exists are skipped
# (skip_existing), killed ones continue from their last snapshot (resume), failed ones run again. Choose the layout regime with the `layouts`
# group (layouts=fixed|fresh, part of the run directory name), not with env.fresh_layouts.
defaults:
  - /variant: scratch
  - /layouts: fixed
  - _self_

compute:
  threads: 1                # one torch thread per job: jobs run in parallel (joblib: one per core)
skip_existing: true
resume: true              # a killed job continues from <run_dir>/resume.pt (none yet: starts fresh)

train:
  episodes: 50000
  progress: false         # parallel jobs: no progress bars in the logs
log:
  every: 1000
  plot: false             # no per-run figure: python -m keys_rl.report draws every run's curves

eval:
  episodes: 1000          # per evaluation set: 100 maps (unseen) or spawn draws (train) x 10 targets
  env_sets: [train, unseen_env, unseen_classes]
  baselines: [random, oracle, oracle_paper]
  seed: 100000            # the same evaluation episodes for every agent and baseline
  baseline_cache: ~/.cache/keys_rl/baselines  # the baselines' results, computed once per env id for all its jobs

hydra:
  sweep:
    dir: outputs/sweeps/paper
    subdir: ${layouts}/${variant}/env${env.id}_seed${seed}
  sweeper:
    params:
      env.id: range(0,20)
      seed: range(0,10)
      variant: scratch,pretrained,target_blind
