"""``python -m keys_rl.maps_io``: validate a map file, export a generator environment, convert a scene graph.

The format, parser and converters live in :mod:`keys_rl.world.maps`; ``convert`` reads a
Hydra / Kimera 3D scene graph (:mod:`keys_rl.world.maps.dsg`, ``pip install 'keys_rl[dsg]'``)::

    python -m keys_rl.maps_io convert dsg.json home.json --labels uhumans2_apartment --visibility-radius 2.0
"""

from __future__ import annotations

import argparse

from keys_rl.cli import run_cli
from keys_rl.world import Ontology, WorldConfig, environment, from_generated, load_map, save_map
from keys_rl.world.maps.dsg import from_scene_graph

__all__ = ["main"]


def main(argv=None) -> int:
    """``python -m keys_rl.maps_io validate FILE`` | ``export-env ID OUT`` | ``convert SCENE OUT``."""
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
    c = sub.add_parser("convert", help="convert a Hydra/Kimera 3D scene graph (dsg.json) into a map file")
    c.add_argument("scene")
    c.add_argument("out")
    c.add_argument("--labels", default=None, help="label map: a Hydra label space (uhumans2_apartment, mpcat40, ...), "
                   "another conf/labels/<name>.yaml or a YAML path (default: the label space the file's metadata "
                   "names, else the hydra name table)")
    c.add_argument("--places-layer", default="PLACES", help="the scene-graph layer whose nodes become poses")
    c.add_argument("--visibility-radius", type=float, default=2.0,
                   help="metres: objects without an object-place edge are seen from the places this close (default 2)")
    c.add_argument("--ontology", default="paper")
    c.add_argument("--vocab", default="bundled", help="vocab source name whose vectors the classes must have")
    c.add_argument("--compact", action="store_true", help="compact JSON (no whitespace)")
    args = parser.parse_args(argv)

    @run_cli
    def body():
        if args.command == "validate":
            m = load_map(args.file, args.ontology, vocab=args.vocab)
            print(f"{args.file}: valid. {m!r}; rooms {list(m.rooms)}")
        elif args.command == "convert":
            m = from_scene_graph(args.scene, args.ontology, args.vocab, labels=args.labels,
                                 places_layer=args.places_layer, visibility_radius=args.visibility_radius)
            path = save_map(m, args.out, compact=args.compact)
            meta = m.meta
            print(f"wrote {path}: {m!r}; rooms {list(m.rooms)}; extra classes {list(m.extra_classes)}; "
                  f"{meta['objects_without_place_edges']} objects without object-place edges (visibility within "
                  f"{meta['visibility_radius']} m); objects without a position: "
                  f"{meta['objects_without_position']['kept']} kept (seen from their places), "
                  f"{meta['objects_without_position']['dropped']} dropped; labels kept unmapped {meta['labels_kept_unmapped']}, "
                  f"dropped {meta['labels_dropped']}; {meta['place_components']} connected piece(s) of places"
                  + ("" if meta["place_components"] == 1 else " (evaluate with path metrics plays on the largest)"))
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
