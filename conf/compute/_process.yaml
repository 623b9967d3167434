# The process settings every compute mode shares (conf/compute/<mode>.yaml includes this file).
threads: null           # torch.set_num_threads; null: 1 thread for small updates, else all cores (keys_rl/compute/process.py)
device: cpu             # cpu | cuda | cuda:N
deterministic_algorithms: true  # torch.use_deterministic_algorithms: same seed, same numbers with any thread count
