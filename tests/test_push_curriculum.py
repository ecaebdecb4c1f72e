"""The push curriculum of ``kresl train`` (kresl_warp/training/curriculum.py): the top push magnitude
moves by the falls per push, within [start, env.push.force[1]]; in a real
training run the world's pushes follow the level, the run's config keeps the configured range, and
``--resume`` continues at the level reached."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from kresl_warp.envs import NominalPrior
from kresl_warp.errors import BadInput
from kresl_warp.train import CHECKPOINT, PPOConfig, Trainer, preset_config
from kresl_warp.training.config import PushCurriculumConfig
from kresl_warp.training.curriculum import PushCurriculum


def test_the_level_follows_the_fall_rate_within_its_bounds():
    cfg = PushCurriculumConfig(enabled=True, start=350.0, step=50.0, min_pushes=10, raise_below=0.3,
                               lower_above=0.6)
    c = PushCurriculum(cfg, final=500.0, floor=100.0)
    assert c.level == 350.0
    assert not c.update(5, 0) and c.level == 350.0  # 5 pushes: too few to decide
    assert c.update(5, 1) and c.level == 400.0  # 10 pushes, one fall: up
    assert c.update(10, 7) and c.level == 350.0  # 7 falls in 10 pushes: down
    assert not c.update(12, 9) and c.level == 350.0  # never below start
    assert not c.update(10, 4) and c.level == 350.0  # 40 %: between the thresholds, stays
    for want in (400.0, 450.0, 500.0, 500.0):  # up to env.push.force[1] and no further
        c.update(20, 0)
        assert c.level == want
    state = c.state_dict()
    d = PushCurriculum(cfg, final=500.0, floor=100.0)
    d.load_state_dict(state)
    assert d.level == 500.0


def test_bounds_and_bad_thresholds():
    cfg = PushCurriculumConfig(enabled=True, start=1000.0)
    assert PushCurriculum(cfg, final=900.0, floor=100.0).level == 900.0  # start above the range
    assert PushCurriculum(PushCurriculumConfig(start=50.0), final=900.0, floor=100.0).level == 100.0
    with pytest.raises(BadInput, match="raise_below"):
        PushCurriculum(PushCurriculumConfig(raise_below=0.6, lower_above=0.5), final=900.0)


def _curriculum_run(kernel_file, iterations: int):
    cfg = preset_config("fast", num_envs=8, device="cpu", seed=3, terrain="flat")
    cfg.ppo = PPOConfig(num_steps_per_env=16, num_learning_epochs=1, num_mini_batches=1)
    cfg.total_steps = iterations * cfg.rollout_steps
    cfg.kernel = str(kernel_file)
    cfg.best_window = 0
    cfg.random_episode_start = False
    env = cfg.env
    env.episode_s = 0.05  # 10 control steps: episodes end in time-outs, before a push can fell anyone
    env.push.force = (100.0, 900.0)
    env.push.interval = (0.01, 0.02)  # a push drawn every 2-4 control steps: 32-64 an iteration
    cfg.push_curriculum = PushCurriculumConfig(enabled=True, start=150.0, step=300.0, min_pushes=30,
                                               raise_below=0.5, lower_above=0.9)
    return cfg


def test_training_pushes_follow_the_level_and_resume_keeps_it(tmp_path, kernel_file):
    out = tmp_path / "run"
    cfg = _curriculum_run(kernel_file, iterations=2)
    seen = []

    def record(trainer, row):
        # the push being applied now was drawn from the range of the rollout just finished
        mags = np.linalg.norm(trainer.env.world.push_force.numpy(), axis=1)
        seen.append((row["push_force_max"], float(mags.max()), trainer.curriculum.level))

    Trainer(cfg, out, NominalPrior(), on_iteration=record, log=lambda s: None).run()
    # iteration 1 ran at 150 N; its pushes felled no one, which raised the level to 450 for iteration 2
    assert [s[0] for s in seen] == [150.0, 450.0]
    assert seen[0][1] <= 150.0 + 1e-3
    assert 150.0 < seen[1][1] <= 450.0 + 1e-3  # magnitudes above the old top: the new range acts
    with open(out / "metrics.csv", newline="") as f:
        assert [float(r["push_force_max"]) for r in csv.DictReader(f)] == [150.0, 450.0]
    doc = json.loads((out / "train.json").read_text())
    assert doc["train"]["env"]["push"]["force"] == [100.0, 900.0]  # the configured range, not the level
    assert torch.load(out / CHECKPOINT, weights_only=False)["push_curriculum"]["level"] == 750.0

    cfg3 = _curriculum_run(kernel_file, iterations=3)
    seen.clear()
    Trainer(cfg3, out, NominalPrior(), resume=True, on_iteration=record, log=lambda s: None).run()
    assert [s[0] for s in seen] == [750.0]  # iteration 3 continues at the level reached
