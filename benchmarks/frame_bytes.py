"""Bytes per stored frame: a replay buffer of collected frames, full observations against ``compact=True``.

Run by hand:

    python benchmarks/frame_bytes.py                  # env 0 (the paper's maps), 1000 frames
    python benchmarks/frame_bytes.py --frames 2000 --env-id 0 1 2

A TorchRL ``Collector`` with TorchRL's random policy fills a ``ReplayBuffer(LazyTensorStorage)``
with the same frames twice: from ``SemanticMapEnv`` and from ``SemanticMapEnv(compact=True)``.
Printed: the storage's bytes per frame of each (every tensor of the storage, root and
``"next"``) and their ratio, and the bytes of the compact env's map bank (stored once).
"""

from __future__ import annotations

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer

from keys_rl import SemanticMapEnv


def stored_bytes(compact: bool, frames: int, env_ids: list[int], batch: int) -> tuple[float, int]:
    """``(bytes per frame, frames stored)`` of a buffer filled by a random-policy collector."""
    env = SemanticMapEnv(batch_size=batch, env_id=env_ids, compact=compact, validate_actions=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames))
    collector = Collector(env, None, frames_per_batch=batch * 10, total_frames=frames)
    for data in collector:
        buffer.extend(data.reshape(-1))
    collector.shutdown()
    storage = buffer.storage._storage
    total = sum(t.numel() * t.element_size() for t in storage.values(True, True))
    return total / len(buffer), len(buffer)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--env-id", type=int, nargs="+", default=[0])
    ap.add_argument("--batch", type=int, default=10)
    args = ap.parse_args()
    torch.manual_seed(0)
    full, n = stored_bytes(False, args.frames, args.env_id, args.batch)
    compact, _ = stored_bytes(True, args.frames, args.env_id, args.batch)
    bank = SemanticMapEnv(env_id=args.env_id, compact=True).map_bank
    bank_bytes = sum(t.numel() * t.element_size() for t in bank.values(True, True))
    print(f"frames stored: {n} (env {args.env_id})")
    print(f"full observations: {full / 1024:10.1f} KiB per frame")
    print(f"compact=True:      {compact / 1024:10.1f} KiB per frame  ({full / compact:.0f}x fewer bytes)")
    print(f"map bank (once):   {bank_bytes / 1024:10.1f} KiB")


if __name__ == "__main__":
    main()
