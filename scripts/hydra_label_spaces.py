"""Writes conf/labels/<space>.yaml for every label space of a Hydra checkout (MIT-SPARK/Hydra).

Each file holds the space's label ids -> names (read from Hydra's
``config/label_spaces/<space>_label_space.yaml``) and, per ontology, the class of each name
by the rule of :func:`keys_rl.world.maps.labels.label_space_table` (a name table such as
``conf/labels/hydra.yaml``, then the bundled word vectors). Rerun it after editing a name table::

    python scripts/hydra_label_spaces.py /path/to/Hydra             # a work tree
    python scripts/hydra_label_spaces.py /path/to/Hydra.git --git   # a bare git directory (reads HEAD)
    python scripts/hydra_label_spaces.py --rewrite                  # the shipped files' own names (no checkout)

``--table ONTOLOGY=NAME`` adds an ontology's name table (default ``paper=hydra``; e.g.
``--table household=hydra_household`` once that table exists).
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import yaml

from keys_rl.world import load_vectors
from keys_rl.world.maps.labels import LABELS_DIR, label_space_table, label_spaces, load_label_map

SPACES = "config/label_spaces"
SUFFIX = "_label_space.yaml"


def read_hydra(root: Path, git: bool) -> tuple[dict[str, dict], str]:
    """``({space: {id: name}}, where)`` of the label spaces of a Hydra checkout."""
    if git:
        def run(*args):
            return subprocess.run(["git", f"--git-dir={root}", *args], check=True, capture_output=True,
                                  text=True).stdout
        commit = run("rev-parse", "HEAD").strip()
        files = {f: run("show", f"HEAD:{f}") for f in run("ls-tree", "-r", "--name-only", "HEAD", SPACES).split()}
        where = f"MIT-SPARK/Hydra@{commit}"
    else:
        files = {str(p.relative_to(root)): p.read_text() for p in sorted((root / SPACES).glob("*" + SUFFIX))}
        where = str(root)
    out = {}
    for path, text in sorted(files.items()):
        if path.endswith(SUFFIX):
            data = yaml.safe_load(text)
            out[Path(path).name[:-len(SUFFIX)]] = {int(e["label"]): str(e["name"]) for e in data["label_names"]}
    return out, where


def _s(value) -> str:
    """``value`` as a YAML flow scalar (quoted where YAML needs it)."""
    return yaml.safe_dump([value], default_flow_style=True, width=10**6).strip()[1:-1]


def render(space: str, names: dict[int, str], tables: dict[str, str], source: str) -> str:
    """The YAML text of one label space's file."""
    wv = load_vectors()
    lines = [f"# Hydra label space {space!r}: label ids -> names from {source},",
             f"# config/label_spaces/{space}{SUFFIX}; the classes per ontology by the rule of",
             "# keys_rl.world.maps.labels.label_space_table (comments: which step of it). Written by",
             "# scripts/hydra_label_spaces.py: do not edit by hand (edit the name table and rerun it).",
             f"name: {space}", f"source: {_s(source)}", "names:"]
    lines += [f"  {k}: {_s(v)}" for k, v in sorted(names.items())]
    lines.append("ontologies:")
    for onto, table_name in tables.items():
        table = load_label_map(table_name)
        lines += [f"  {onto}:  # the name table conf/labels/{table_name}.yaml", "    classes:"]
        for key, (cls, why) in label_space_table(names, table, lambda w: w in wv).items():
            lines.append(f"      {_s(key)}: {_s(cls)}  # {why}")
        if table.rooms:
            lines.append("    rooms:")
            lines += [f"      {_s(k)}: {_s(v)}" for k, v in table.rooms.items()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("hydra", nargs="?", help="a Hydra work tree, or with --git its git directory")
    parser.add_argument("--git", action="store_true", help="read HEAD of a git directory")
    parser.add_argument("--rewrite", action="store_true", help="rewrite the shipped files from their own names")
    parser.add_argument("--table", action="append", default=[], metavar="ONTOLOGY=NAME",
                        help="an ontology's name table (default paper=hydra)")
    args = parser.parse_args(argv)
    tables = dict(t.split("=", 1) for t in args.table) or {"paper": "hydra"}
    if args.rewrite:
        spaces = {}
        for space in label_spaces():
            data = yaml.safe_load((LABELS_DIR / f"{space}.yaml").read_text())
            spaces[space] = (data["names"], data["source"])
    elif args.hydra:
        found, where = read_hydra(Path(args.hydra), args.git)
        spaces = {s: (n, where) for s, n in found.items()}
    else:
        parser.error("give a Hydra checkout or --rewrite")
    for space, (names, source) in spaces.items():
        path = LABELS_DIR / f"{space}.yaml"
        path.write_text(render(space, names, tables, source))
        print(f"wrote {path} ({len(names)} labels)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
