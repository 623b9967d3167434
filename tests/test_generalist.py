"""Training across many environment ids (``env.train_ids``) and the ``+experiment=generalist`` preset."""

import pytest
import torch
from omegaconf import OmegaConf
from test_train import ROOT, TINY, compose_cfg

from keys_rl.envs import make_env
from keys_rl.errors import ConfigError
from keys_rl.train import train



def test_train_ids_give_every_row_episode_its_id():
    cfg = OmegaConf.load(ROOT / "conf" / "env" / "paper.yaml")
    assert cfg.train_ids is None and make_env(cfg, batch_size=2).env_ids == [0]  # the default: env.id alone
    cfg.train_ids = {"start": 5, "count": 3}
    env = make_env(cfg, batch_size=4, fresh_layouts=True)
    assert env.env_ids == [5, 6, 7]
    env.reset()
    assert env.current_env_ids.tolist() == [5, 6, 7, 5]  # row b plays id start + b % count
    assert make_env(cfg, "unseen_env", batch_size=2).env_ids[0] == 1000  # held-out sets are untouched
    cfg.train_ids = {"start": 990, "count": 20}
    with pytest.raises(ConfigError, match="env.train_ids.*held-out range 1000..1099"):
        make_env(cfg, batch_size=2)
    cfg.train_ids = {"start": 0, "count": 0}
    with pytest.raises(ConfigError, match="env.train_ids.count"):
        make_env(cfg, batch_size=2)


def test_generalist_preset(tmp_path):
    cfg = compose_cfg("+experiment=generalist")
    assert cfg.env.fresh_layouts and cfg.layouts == "fresh" and cfg.env.train_ids == {"start": 0, "count": 1000}
    assert list(cfg.eval.env_sets) == ["train", "unseen_env", "unseen_classes"]
    tiny = compose_cfg("+experiment=generalist", *TINY, "env.train_ids.count=4", "train.episodes=64",
                       "train.batch_size=32", "eval.episodes=32", "eval.batch_size=32", "eval.baselines=[]",
                       "log.plot=false", f"run_dir={tmp_path}")
    torch.manual_seed(0)
    metrics = train(tiny)
    assert metrics["train"]["env_ids"] == [0, 1, 2, 3]  # the train set plays all training ids
    assert metrics["unseen_classes"]["env_ids"][0] == 1000 and (tmp_path / "policy.pt").is_file()
