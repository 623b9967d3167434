"""Odd but real inputs through the real entry points (issue 35): each ends with exit 0 and sane output, or with
exit 2 and one paragraph that names the file or key and the fix, never a traceback.

File-system errors, maps that validate accepts but a query used to crash on, config values nobody checked,
checkpoints with NaN weights and map paths that Hydra's override grammar misreads. The CLIs run in-process
(``main(argv)``: the same code as ``python -m``) where that is enough, as subprocesses where the command line
itself (Hydra's) is what is tested.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from keys_rl.store.checkpoint import load_checkpoint, save_checkpoint
from keys_rl.cli import check_overrides, quote_path_overrides
from keys_rl.conf import CONF_DIR
from keys_rl.config_values import check_config_values, check_device
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.maps_io import main as maps_io
from keys_rl.nn import build_actor
from keys_rl.query import main as query_main
from keys_rl.world import Ontology

ROOT = Path(__file__).resolve().parent.parent
APARTMENT = ROOT / "examples" / "apartment.json"
MODEL = {"gcn_channels": [16], "mlp_channels": [16, 8]}


def _map(path: Path, poses, landmarks=(), edges=(), visibility=()) -> Path:
    path.write_text(json.dumps({"format": "keys_rl.map", "version": 1, "poses": list(poses),
                                "landmarks": list(landmarks), "edges": list(edges), "visibility": list(visibility)}))
    return path


def _one_paragraph(capsys, *words) -> str:
    out, err = capsys.readouterr()
    err = err.strip()
    assert err.startswith("error: ") and "Traceback" not in err and "\n\n" not in err, err
    assert all(w in " ".join(err.split()) for w in words), err
    return err


def _exits_2(fn, *args):
    with pytest.raises(SystemExit) as exit_:
        fn(*args)
    assert exit_.value.code == 2


def _cli(module: str, *args, cwd=ROOT):
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


# ------------------------------------------------------------------ file-system errors
def test_an_unreadable_map_is_one_line_naming_it(tmp_path, capsys, monkeypatch):
    """A map the process may not read (PermissionError): validate and query say so with the path, exit 2."""
    path = _map(tmp_path / "flat.json", [{"id": "a"}])
    real = Path.read_bytes

    def denied(self):
        if self == path:
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)

    monkeypatch.setattr(Path, "read_bytes", denied)
    _exits_2(maps_io, ["validate", str(path)])
    _one_paragraph(capsys, str(path), "Permission denied", "Fix:")
    _exits_2(query_main, ["--map", str(path), "--target", "keys", "--policy", "oracle"])
    _one_paragraph(capsys, str(path), "Permission denied")


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root reads any file")
def test_a_map_without_read_permission(tmp_path, capsys):
    path = _map(tmp_path / "flat.json", [{"id": "a"}])
    path.chmod(0)
    _exits_2(maps_io, ["validate", str(path)])
    _one_paragraph(capsys, str(path), "Permission denied")


def test_run_directories_that_cannot_be_made_exit_2_before_hydra(tmp_path, capsys):
    """``hydra.run.dir`` or ``run_dir`` where a file is, or under one: exit 2 naming the key, nothing created."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for config, arg, words in (("evaluate", f"hydra.run.dir={blocker}", ("hydra.run.dir", "File exists")),
                               ("evaluate", f"hydra.run.dir={blocker}/run", ("hydra.run.dir", "Not a directory")),
                               ("config", f"run_dir={blocker}", ("run_dir", str(blocker), "in the way"))):
        _exits_2(check_overrides, config, [arg])
        _one_paragraph(capsys, *words)
    check_overrides("config", [f"run_dir={tmp_path / 'new' / 'run'}"])  # a folder that can be made: no error
    assert not (tmp_path / "new").exists()


def test_a_read_only_run_directory_through_the_cli(tmp_path):
    """``python -m keys_rl.train`` with a run directory the process may not create: exit 2, one line."""
    target = "/proc/1/run" if not os.access("/proc/1", os.W_OK) and Path("/proc/1").is_dir() else None
    if target is None:
        os.chmod(tmp_path, 0o500)
        target = str(tmp_path / "run")
        if os.access(tmp_path, os.W_OK):
            pytest.skip("no folder this process may not write")
    proc = _cli("keys_rl.train", f"hydra.run.dir={target}", "train.episodes=1", "compute.threads=1")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "HYDRA_FULL_ERROR" not in proc.stderr
    assert "hydra.run.dir" in proc.stderr and "Permission denied" in proc.stderr, proc.stderr


# ------------------------------------------------------------------ maps validate accepts
def test_query_on_a_map_without_landmarks_or_with_one_pose(tmp_path, capsys):
    """No landmarks (2 poses), or one bare pose: the learned policy answers (uniform / 1.0), the plot is drawn."""
    two = _map(tmp_path / "two.json", [{"id": "a"}, {"id": "b"}], edges=[{"source": "a", "target": "b"}])
    one = _map(tmp_path / "one.json", [{"id": "solo"}])
    assert query_main(["--map", str(two), "--target", "keys", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [round(p["probability"], 4) for p in out["poses"]] == [0.5, 0.5]
    assert query_main(["--map", str(one), "--target", "keys", "--plot", str(tmp_path / "one.png")]) == 0
    rows = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip().startswith("1 ")]
    assert len(rows) == 1 and "solo" in rows[0] and "1.0000" in rows[0]
    assert (tmp_path / "one.png").stat().st_size > 5_000


def test_a_huge_map_name_is_shortened_in_the_table_and_plot(tmp_path, capsys):
    data = json.loads(APARTMENT.read_text())
    data["name"] = "flat " * 200_000
    path = tmp_path / "named.json"
    path.write_text(json.dumps(data))
    png = tmp_path / "named.png"
    assert query_main(["--map", str(path), "--target", "keys", "--policy", "oracle", "--top", "2", "--plot", str(png)]) == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert len(head) < 200 and "characters" in head and png.stat().st_size > 20_000
    assert maps_io(["validate", str(path)]) == 0
    assert len(capsys.readouterr().out) < 400


# ------------------------------------------------------------------ config values
@pytest.mark.parametrize("key, value, words", [
    ("seed", "abc", ["seed='abc'", "2**63 - 1"]), ("seed", -1, ["seed=-1"]), ("seed", 10**23, ["seed=1"]),
    ("compute.device", "tpu9", ["compute.device='tpu9'", "cpu, cuda"]), ("train.lr", "fast", ["train.lr='fast'", "positive"]),
    ("train.lr", float("nan"), ["train.lr=nan"]), ("train.snapshot_every", -5, ["train.snapshot_every=-5", ">= 0"]),
    ("compute.threads", 0, ["compute.threads=0"]), ("train.gamma", "abc", ["train.gamma='abc'", "[0, 1]"]), ("train.gamma", 1.5, ["1.5"]),
    ("algo.epochs", 0, ["algo.epochs=0"]), ("algo.lmbda", -0.1, ["algo.lmbda=-0.1"]), ("eval.episodes", 2.5, ["eval.episodes=2.5"]), ("resume", "yes", ["resume='yes'"]),
])
def test_config_values_are_checked_naming_the_key(key, value, words):
    cfg = OmegaConf.create({"seed": 0, "compute": {"device": "cpu"}, "train": {"lr": 3e-3, "snapshot_every": 5000}})
    OmegaConf.update(cfg, key, value, force_add=True)
    with pytest.raises(ConfigError) as err:
        check_config_values(cfg)
    assert all(w in str(err.value) for w in words) and "Fix:" in str(err.value), str(err.value)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_device_cuda_without_cuda_says_so():
    with pytest.raises(ConfigError) as err:
        check_device("cuda")
    assert "CUDA" in str(err.value) and "device=cpu" in str(err.value)
    assert check_device("cpu") == torch.device("cpu")


def test_bad_config_values_through_the_clis(tmp_path):
    """Hydra's own path for these was exit 1 with 'Set the environment variable HYDRA_FULL_ERROR=1'."""
    proc = _cli("keys_rl.evaluate", "seed=abc", "eval.episodes=2", f"hydra.run.dir={tmp_path / 'e'}")
    assert proc.returncode == 2 and "seed='abc'" in proc.stderr and "HYDRA_FULL_ERROR" not in proc.stderr
    proc = _cli("keys_rl.train", "train.snapshot_every=-5", "train.episodes=1", "compute.threads=1",
                f"hydra.run.dir={tmp_path / 't'}")
    assert proc.returncode == 2 and "train.snapshot_every=-5" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "t" / "policy.pt").exists()


# ------------------------------------------------------------------ checkpoints
def test_a_checkpoint_with_nan_weights_is_refused_on_load(tmp_path, capsys):
    onto = Ontology.load("paper")
    path = tmp_path / "policy.pt"
    save_checkpoint(path, build_actor(MODEL, {"source": "bundled"}, onto), model_cfg=MODEL,
                    vocab_cfg={"source": "bundled"}, ontology=onto)
    assert load_checkpoint(path)["format"]
    payload = torch.load(path, weights_only=True)
    name = next(k for k, v in payload["state_dict"].items() if v.is_floating_point() and v.dim() == 2)
    payload["state_dict"][name][0, 0] = float("nan")
    torch.save(payload, path)
    with pytest.raises(KeysRLError, match="non-finite weights"):
        load_checkpoint(path)
    _exits_2(query_main, ["--map", str(APARTMENT), "--target", "keys", "--checkpoint", str(path)])
    _one_paragraph(capsys, str(path), "non-finite weights", name, "Fix:")


# ------------------------------------------------------------------ map paths on Hydra's command line
def test_path_overrides_are_quoted_for_hydra(tmp_path):
    odd = tmp_path / "my flat (ü), v2=x.json"
    odd.write_text("{}")
    both = [str(tmp_path / "a.json"), str(tmp_path / "b.json")]
    assert quote_path_overrides([f"eval.map={odd}", "env.id=3"]) == [f"eval.map='{odd}'", "env.id=3"]
    assert quote_path_overrides([f"eval.map={','.join(both)}"]) == [f"eval.map={','.join(both)}"]  # a sweep
    assert quote_path_overrides(["eval.map=/nowhere/ü.json"]) == ["eval.map='/nowhere/ü.json'"]  # Hydra can't read it
    assert quote_path_overrides(["policy=/it's/a b.pt"]) == ['policy="/it\'s/a b.pt"']


def test_an_override_hydra_cannot_read_says_how_to_quote(capsys):
    _exits_2(check_overrides, "evaluate", ["env.id=(3"])
    _one_paragraph(capsys, "env.id=(3", "Hydra's override grammar", "quote the value")


def test_evaluate_takes_a_map_path_with_space_comma_equals_and_umlaut(tmp_path):
    odd = tmp_path / "my flat (ü), v2=x.json"
    odd.write_text(APARTMENT.read_text())
    proc = _cli("keys_rl.evaluate", f"eval.map={odd}", "policy=oracle", "eval.episodes=4", "eval.progress=false",
                f"hydra.run.dir={tmp_path / 'run'}")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["episodes"] == 4


def test_every_shipped_config_passes_the_value_rules():
    """The rules refuse no shipped configuration: each experiment and algorithm, evaluate's and pretrain's."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        runs = [("config", [f"+experiment={p.stem}"]) for p in sorted((CONF_DIR / "experiment").glob("[!_]*.yaml"))]
        runs += [("config", [f"algo={p.stem}"]) for p in sorted((CONF_DIR / "algo").glob("[!_]*.yaml"))]
        for name, overrides in runs + [("evaluate", []), ("pretrain", [])]:
            check_config_values(compose(name, overrides=overrides))
