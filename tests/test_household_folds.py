"""scripts/household_folds.py's report: pooled figures, a gate chosen on the selection folds only, the page block."""

import importlib.util
from argparse import Namespace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("household_folds", ROOT / "scripts" / "household_folds.py")
hf = importlib.util.module_from_spec(spec)
spec.loader.exec_module(hf)


def summary(success: dict, steps: float = 2.0, episodes: int = 10) -> dict:
    per = {c: {"success_rate": s, "steps_to_target": steps, "episodes": episodes} for c, s in success.items()}
    mean = sum(success.values()) / len(success)
    return {"success_rate": mean, "steps_to_target": steps, "episodes": episodes * len(success), "per_class": per}


def fold(best_gate: str, classes=("a", "b")) -> dict:
    res = {p: summary({c: 0.5 for c in classes}) for p in (*hf.BASELINES, "aware", "blind", hf.CONTROL)}
    res["oracle"] = summary({c: 1.0 for c in classes})
    for gate in hf.GATES:
        name = hf.gate_name(gate)
        res[name] = summary({c: 0.9 if name == best_gate else 0.6 for c in classes})
    res["similarity"] = {c: 0.5 for c in classes}
    return res


def test_pooled_weights_by_episodes():
    a = {"p": {"success_rate": 1.0, "steps_to_target": 2.0, "episodes": 30}}
    b = {"p": {"success_rate": 0.5, "steps_to_target": 4.0, "episodes": 10}}
    success, steps, episodes = hf.pooled([a, b], "p")
    assert episodes == 40 and abs(success - 35 / 40) < 1e-12
    assert abs(steps - (2.0 * 30 + 4.0 * 5) / 35) < 1e-12  # steps over the successful episodes


def test_gate_is_chosen_on_the_selection_folds_and_the_block_replaced(tmp_path):
    results = {0: fold("hedge0.4-0.7"), 1: fold("hedge0.4-0.7"), 2: fold("hedge0.2-0.3", ("c", "d"))}
    assert hf.choose_gate([results[0], results[1]]) == "hedge0.4-0.7"  # fold 2 prefers another gate: not read
    doc = tmp_path / "page.md"
    doc.write_text(f"intro\n\n{hf.BEGIN}\nSTALE-BLOCK\n{hf.END}\n\noutro\n")
    args = Namespace(seed=0, episodes=10, eval_episodes=20, eval_seed=1, out=tmp_path)
    hf.write_page(results, [0, 1], args, doc)
    text = doc.read_text()
    assert text.startswith("intro\n") and text.rstrip().endswith("outro") and "STALE-BLOCK" not in text
    assert "reported on folds 2 only" in text and "| hedge (0.4-0.7) |" in text
    assert "| c |" in text and "| a |" not in text.split("Per held-out class")[1]  # per-class: reported folds only
