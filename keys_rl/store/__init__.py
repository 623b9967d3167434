"""What keys_rl writes and reads back: atomic files, JSON-ready values, cached results, checkpoints, resume snapshots.

Import the modules themselves (``keys_rl.store.checkpoint``, ...): they sit at different levels
of the data flow (the atomic writes serve the world's caches, checkpoints need the networks).
"""
