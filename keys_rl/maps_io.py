"""``python -m keys_rl.maps_io``: validate a map file, or export a generator environment as one.

The format, parser and converters live in :mod:`keys_rl.world.maps`.
"""

from __future__ import annotations

import argparse

from keys_rl.cli import run_cli
from keys_rl.world import Ontology, WorldConfig, environment, from_generated, load_map, save_map

__all__ = ["main"]


def main(argv=None) -> int:
    """``python -m keys_rl.maps_io validate FILE`` | ``export-env ID OUT``."""
    parser = argparse.ArgumentParser(prog="python -m keys_rl.maps_io", description="Check or export keys_rl.map files.")
    sub = parser.add_subparsers(dest="command", required=True)
    v = sub.add_parser("validate", help="validate a map file and print a summary")
    v.add_argument("file")
    v.add_argument("--ontology", default="paper")
    v.add_argument("--vocab", default="bundled", help="vocab source name (bundled, glove, sentence)")
    e = sub.add_parser("export-env", help="export a generator environment's layout")
    e.add_argument("env_id", type=int)
    e.add_argument("out")
    e.add_argument("--ontology", default="paper")
    e.add_argument("--compact", action="store_true", help="compact JSON (no whitespace)")
    args = parser.parse_args(argv)

    @run_cli
    def body():
        if args.command == "validate":
            m = load_map(args.file, args.ontology, vocab=args.vocab)
            print(f"{args.file}: valid. {m!r}; rooms {list(m.rooms)}")
        else:
            onto = Ontology.load(args.ontology)
            world = WorldConfig()
            layouts, _ = environment(args.env_id, world, onto)
            meta = {"generator": "keys_rl.world.environment", "env_id": args.env_id, "ontology": onto.name,
                    "world": world.to_dict()}
            smap = from_generated(layouts, onto, name=f"generator environment {args.env_id}", meta=meta)
            path = save_map(smap, args.out, compact=args.compact)
            print(f"wrote {path} ({path.stat().st_size} bytes)")
        return 0

    return body()


if __name__ == "__main__":
    raise SystemExit(main())
