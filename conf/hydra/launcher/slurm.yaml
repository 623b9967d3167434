# SLURM through submitit, one CPU per agent (the grid presets set compute.threads=1):
#   python -m keys_rl.train -m +experiment=paper hydra/launcher=slurm hydra.launcher.partition=<name>
# One job array; a failed agent writes failed.json and does not stop the others.
defaults:
  - submitit_slurm

timeout_min: 60           # one agent: ~4 min training + ~1 min evaluation on one core, plus pre-training once
cpus_per_task: 1
mem_gb: 4
array_parallelism: 256
