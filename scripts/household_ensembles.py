"""Fold 0 (a selection fold): which pairs of networks gain when their logits are mixed, on the study's episodes.

Needs the study's fold-0 runs (``scripts/household_folds.py --folds 0``) and a second seed of each:

    python -m keys_rl.train +experiment=household seed=1 run_dir=outputs/household_folds/fold0/aware_seed1 \\
        "eval.env_sets=[unseen_classes]" "eval.baselines=[]" eval.episodes=2000
    python -m keys_rl.train +experiment=household seed=1 model.target_blind=true \\
        run_dir=outputs/household_folds/fold0/blind_seed1 "eval.env_sets=[unseen_classes]" "eval.baselines=[]" eval.episodes=2000
    python scripts/household_ensembles.py

Prints held-out success and steps of each network and of half-and-half mixtures (aware + aware,
blind + blind, aware + blind) and of the hedge, every row on the same 2,000 episodes
(``torch.manual_seed(100000)`` before each, as the study).
"""

import importlib.util
import sys
from argparse import Namespace
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
spec = importlib.util.spec_from_file_location("household_folds", ROOT / "scripts" / "household_folds.py")
hf = importlib.util.module_from_spec(spec)
spec.loader.exec_module(hf)

from keys_rl.evaluate import evaluate  # noqa: E402
from keys_rl.world import Ontology  # noqa: E402


def main() -> None:
    torch.set_num_threads(1)
    args = Namespace(seed=0, episodes=50000, eval_episodes=2000, eval_seed=100000)
    onto = Ontology.load(hf.fold_name(0, 5))
    env_cfg = hf.train_config(ROOT / "outputs" / "unused", 0, 5, args, False).env
    d = ROOT / "outputs" / "household_folds" / "fold0"
    a0, a1, b0, b1 = d / "aware/policy.pt", d / "aware_seed1/policy.pt", d / "blind/policy.pt", d / "blind_seed1/policy.pt"
    rows = [("aware s0", str(a0)), ("aware s1", str(a1)), ("blind s0", str(b0)), ("blind s1", str(b1)),
            ("aware s0 + aware s1, 0.5", hf.hedged(a0, a1, onto, hf.CONTROL_GATE)),
            ("blind s0 + blind s1, 0.5", hf.hedged(b0, b1, onto, hf.CONTROL_GATE)),
            ("aware s0 + blind s0, 0.5", hf.hedged(a0, b0, onto, hf.CONTROL_GATE)),
            ("aware s1 + blind s1, 0.5", hf.hedged(a1, b1, onto, hf.CONTROL_GATE)),
            ("aware s1 + blind s1, hedge 0.4-0.7", hf.hedged(a1, b1, onto, (0.4, 0.7, 1.0)))]
    for name, pol in rows:
        torch.manual_seed(100000)
        m = evaluate(pol, env_cfg, env_set="unseen_classes", episodes=2000, seed=100000, batch_size=1000, path=False, progress=False)
        print(f"{name:40s} {m['success_rate']:.4f} {m['steps_to_target']:.3f}", flush=True)


if __name__ == "__main__":
    main()
