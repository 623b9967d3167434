"""The package's shape: imports follow the data flow, modules and definitions stay small.

Data flows one way (``../DESIGN.md``): ontology and vocabulary -> world -> env -> policy ->
loss -> collection and checkpoints -> entry points -> report. Each module of ``keys_rl`` sits
at one level of that flow (:data:`LEVELS`) and may import only modules at its own level or
below; the shared helpers (keys, errors, masks, ...) sit at level 0. The checks read the
source with :mod:`ast`, so they see every import, also the ones a test run never executes.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "keys_rl"

#: level of each module, by its dotted name below ``keys_rl`` (a package's entry covers its modules)
LEVELS = {
    "keys": 0, "errors": 0, "conf": 0, "masks": 0, "runtime": 0, "plotting": 0, "cli": 0, "jsonio": 0, "atomic": 0,
    "result_cache": 0,
    "world": 1,
    "envs": 2,
    "nn": 3, "baselines": 3,
    "objectives": 4,
    "rollout": 5, "checkpoint": 5, "resume": 5,
    "train": 6, "train_utils": 6, "evaluate": 6, "evaluation": 6, "policy_evaluation": 6, "pretrain": 6, "query": 6, "query_plot": 6,
    "maps_io": 6,
    "algos": 6,
    "report": 7,
    "path_baselines": 3,
    "greedy": 3,
}
MAX_MODULE_LINES = 400
MAX_DEF_LINES = 80
#: a function-local import is allowed only for an optional extra, marked on its line with this comment
OPTIONAL_MARK = "# optional extra"

MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.name not in ("__init__.py", "__main__.py"))


def _name(path: Path) -> str:
    return ".".join(path.relative_to(PACKAGE).with_suffix("").parts)


def _level(dotted: str) -> int | None:
    """Level of ``keys_rl.<dotted>`` (None: not a keys_rl module)."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in LEVELS:
            return LEVELS[".".join(parts[:k])]
    return None


def _imports(tree: ast.AST) -> list[tuple[int, str]]:
    """``(line, dotted name below keys_rl)`` of every keys_rl import in ``tree``."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("keys_rl"):
            base = node.module[len("keys_rl."):] if node.module != "keys_rl" else ""
            found += [(node.lineno, f"{base}.{a.name}".strip(".")) for a in node.names]
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name[len("keys_rl."):]) for a in node.names if a.name.startswith("keys_rl.")]
    return found


def _defs(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            yield node


def _docstring_lines(node) -> int:
    body = getattr(node, "body", [])
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
            and isinstance(body[0].value.value, str):
        return body[0].end_lineno - body[0].lineno + 1
    return 0


def test_every_module_has_a_level():
    assert [m for m in MODULES if _level(_name(m)) is None] == []


@pytest.mark.parametrize("path", MODULES, ids=_name)
def test_imports_follow_the_data_flow(path):
    here = _level(_name(path))
    tree = ast.parse(path.read_text())
    against = [(line, mod, _level(mod)) for line, mod in _imports(tree)
               if (_level(mod) or 0) > here]
    assert against == [], f"{_name(path)} (level {here}) imports modules further down the data flow"


@pytest.mark.parametrize("path", MODULES, ids=_name)
def test_modules_stay_small(path):
    assert len(path.read_text().splitlines()) <= MAX_MODULE_LINES


@pytest.mark.parametrize("path", MODULES, ids=_name)
def test_functions_stay_small(path):
    """No function over :data:`MAX_DEF_LINES` lines, docstring not counted (a class counts by its methods)."""
    tree = ast.parse(path.read_text())
    long = [(d.name, d.lineno, d.end_lineno - d.lineno + 1 - _docstring_lines(d)) for d in _defs(tree)
            if not isinstance(d, ast.ClassDef) and d.end_lineno - d.lineno + 1 - _docstring_lines(d) > MAX_DEF_LINES]
    assert long == []


@pytest.mark.parametrize("path", MODULES, ids=_name)
def test_no_function_local_imports(path):
    """Imports sit at the top of the module, where they show its dependencies; optional extras are marked."""
    source = path.read_text()
    lines = source.splitlines()
    local = []
    for d in _defs(ast.parse(source)):
        if isinstance(d, ast.ClassDef):
            continue
        for node in ast.walk(d):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and OPTIONAL_MARK not in lines[node.lineno - 1]:
                local.append((d.name, node.lineno))
    assert sorted(set(local)) == []


def test_the_checks_catch_a_violation(tmp_path):
    """The checkers themselves: a module that breaks each rule is flagged."""
    bad = ("from keys_rl.report import write_report\n\n\ndef f():\n    import json\n" + "    x = 1\n" * 90)
    tree = ast.parse(bad)
    assert any(_level(mod) == 7 for _, mod in _imports(tree))
    assert [d.name for d in _defs(tree) if d.end_lineno - d.lineno + 1 > MAX_DEF_LINES] == ["f"]
    assert any(isinstance(n, ast.Import) for d in _defs(tree) for n in ast.walk(d))
    assert _level("nn.gcn") == 3 and _level("world.maps.parse") == 1 and _level("nowhere") is None
