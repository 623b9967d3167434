"""The reference hash of trained weights: SHA-256 over a checkpoint's tensors in sorted key order (first 16 hex digits).

    python scripts/policy_hash.py outputs/tour/policy.pt [more.pt ...]

Two runs with the same config and seed on one machine give the same hash (bit-for-bit weights); docs/architecture.md
lists the reference hashes of each compute mode with their commands.
"""

from __future__ import annotations

import hashlib
import sys

import torch


def policy_hash(path) -> str:
    """The first 16 hex digits of SHA-256 over the bytes of ``state_dict[k]`` for the keys in sorted order."""
    state = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
    h = hashlib.sha256()
    for key in sorted(state):
        h.update(state[key].detach().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(policy_hash(p), p)
