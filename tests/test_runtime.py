"""Process-wide settings: glibc keeps freed tensor memory for reuse, torch's thread count."""

import subprocess
import sys

from pathlib import Path

import pytest

from keys_rl.errors import ConfigError
from keys_rl.compute.process import set_threads

# In a fresh interpreter: how many blocks glibc serves by mmap (mallinfo2().hblks) while a 4 MB tensor is alive.
_PROBE = """
import ctypes, sys, torch
from keys_rl.compute.process import keep_freed_memory

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
applied = keep_freed_memory(sys.argv[1] == "on")
before = libc.mallinfo2().hblks
x = torch.empty(1024 * 1024)  # 4 MB: above glibc's default mmap threshold, below keys_rl's
during = libc.mallinfo2().hblks
print(applied, during - before)
"""


def _probe(mode: str) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, check=True)
    applied, extra = out.stdout.split()
    return applied, int(extra)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_keep_freed_memory_serves_large_tensors_from_the_heap():
    try:
        default = _probe("off")
    except (subprocess.CalledProcessError, ValueError):
        pytest.skip("not glibc (no mallinfo2)")
    if default != ("False", 1):  # glibc's default: a fresh mapping for the tensor (unmapped when freed)
        pytest.skip(f"without the setting this interpreter already serves 4 MB from the heap ({default}): nothing to show")
    assert _probe("on") == ("True", 0)  # from the heap, where freed blocks are kept for the next tensor


def test_set_threads_sets_torch_and_rejects_bad_values():
    import torch

    before = torch.get_num_threads()
    try:
        assert set_threads(1) == 1 and torch.get_num_threads() == 1
        assert set_threads(None) >= 1
    finally:
        torch.set_num_threads(before)
    for bad in (0, -2, 1.5, True, "2"):
        with pytest.raises(ConfigError, match="threads"):
            set_threads(bad)


def test_configure_process_sets_the_threads_of_every_entry_points_config():
    import torch
    from hydra import compose, initialize_config_dir

    from keys_rl.compute import Compute
    from keys_rl.compute.process import configure_process

    with initialize_config_dir(config_dir=str(Path(__file__).resolve().parent.parent / "conf"), version_base="1.3"):
        for name in ("config", "evaluate", "pretrain"):  # train, evaluate and pretrain all take compute.threads=N
            assert compose(name, overrides=["compute.threads=1"]).compute.threads == 1
    before = torch.get_num_threads()
    try:
        assert configure_process(1, True) == 1 and torch.get_num_threads() == 1
        assert Compute(threads=2).configure_process(None) == 2 and torch.get_num_threads() == 2
        with pytest.raises(ConfigError, match="compute.threads=0"):  # e.g. pretrain threads=0: an error, not ignored
            configure_process(0, True)
    finally:
        torch.set_num_threads(before)


def test_same_seed_same_weights_with_two_threads(tmp_path):
    """The entry points' process settings (deterministic algorithms) make multi-threaded training reproducible:
    without them the CPU backward of an advanced index (index_put with accumulation) sums in a thread-dependent
    order, and two runs with threads=2 ended with different weights."""
    import torch
    from hydra import compose, initialize_config_dir

    from keys_rl.compute.process import configure_process
    from keys_rl.train import train

    before = torch.get_num_threads()
    try:
        configure_process(2, True)
        g = torch.Generator().manual_seed(0)
        idx, v = torch.randint(0, 1000, (64, 1000), generator=g), torch.randn(64, 1000, 64, generator=g)
        base = torch.randn(1000, 64, requires_grad=True)

        def grad():
            base.grad = None
            (base[idx] * v).sum().backward()
            return base.grad.clone()

        first = grad()
        assert all(torch.equal(first, grad()) for _ in range(10))
        conf = Path(__file__).resolve().parent.parent / "conf"
        weights = []
        for k in range(2):
            with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
                cfg = compose("config", overrides=["compute.threads=2", "train.episodes=640", f"run_dir={tmp_path / str(k)}",
                                                   "eval.env_sets=[]", "eval.baselines=[]", "log.plot=false",
                                                   "train.progress=false", "log.logger=none"])
            train(cfg)
            weights.append(torch.load(tmp_path / str(k) / "policy.pt", weights_only=True)["state_dict"])
        assert all(torch.equal(weights[0][key], weights[1][key]) for key in weights[0])
    finally:
        torch.set_num_threads(before)


def test_threads_null_uses_one_thread_for_a_small_update_and_every_core_for_a_large_one(capsys):
    import torch
    from hydra import compose, initialize_config_dir

    from keys_rl.compute.process import AUTO_THREADS_MIN_WORK, auto_threads, configure_process, update_work

    with initialize_config_dir(config_dir=str(Path(__file__).resolve().parent.parent / "conf"), version_base="1.3"):
        default, large = compose("config"), compose("config", overrides=["train.batch_size=1024"])
        stack = compose("config", overrides=["agents=16"])
        proxy, evaluation = compose("pretrain"), compose("evaluate")
    assert default.compute.threads is None and update_work(default) == 64 * 1500  # rows x node slots x layers
    assert update_work(large) == update_work(stack) == 1024 * 1500
    assert update_work(proxy) == 16 * 1500 and update_work(evaluation) == 1000 * 1500
    assert update_work(default) < AUTO_THREADS_MIN_WORK <= update_work(large)
    assert AUTO_THREADS_MIN_WORK <= update_work(evaluation)  # evaluate keeps every core, as before
    assert [auto_threads(update_work(c), cores=4) for c in (default, large, stack)] == [1, 4, 4]
    assert auto_threads(None, cores=3) == 3  # unknown work: every core, as before
    before = torch.get_num_threads()
    try:
        assert configure_process(None, True, default) == 1 and torch.get_num_threads() == 1  # the default run: 1 thread
        assert "compute.threads=null -> 1" in capsys.readouterr().out  # the choice is printed
        assert configure_process(2, True, default) == 2  # compute.threads=N forces N
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("extra", [("compute=fast",), ("agents=2", "+variant=target_blind")],
                         ids=["fast", "stack, fastest, target-blind"])
def test_training_without_the_fill_of_new_tensors_gives_the_weights_of_training_with_it(tmp_path, monkeypatch, extra):
    """configure_process turns PyTorch's filling of uninitialised memory off (FILL_UNINITIALIZED_MEMORY). With the fill
    a read of memory never written sees NaN (floats) or the largest integer; the same weights, bit for bit, show that
    training reads none."""
    import torch
    from test_train import tiny_cfg

    import keys_rl.compute.process as R
    from keys_rl.train import train

    assert R.FILL_UNINITIALIZED_MEMORY is False
    before = torch.utils.deterministic.fill_uninitialized_memory
    weights = {}
    try:
        for fill in (True, False):
            monkeypatch.setattr(R, "FILL_UNINITIALIZED_MEMORY", fill)
            m = train(tiny_cfg(tmp_path / str(fill), "train.episodes=256", "eval.episodes=64", "eval.batch_size=64",
                               "log.plot=false", "log.logger=none", *extra))
            assert torch.utils.deterministic.fill_uninitialized_memory is fill
            paths = [a["checkpoint"] for a in m["agents"]] if "agents" in m else [m["checkpoint"]]
            weights[fill] = [torch.load(p, weights_only=True)["state_dict"] for p in paths]
    finally:
        torch.utils.deterministic.fill_uninitialized_memory = before
    for a, b in zip(weights[True], weights[False]):
        assert all(torch.equal(a[k], b[k]) for k in a)
