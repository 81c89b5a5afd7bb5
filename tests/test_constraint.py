"""The Lagrange multiplier on the violation rate (warpcrowd/constraint.py): the dual step against hand-computed
values, its reward on a violating step in the task, and its round trip through a checkpoint."""

import os
import sys

import pytest
import torch
import warp as wp

from physics_fixtures import forge_violations
from warpcrowd.config import ConfigError, ConstraintConfig, CrowdConfig, SceneConfig, WarpCrowdConfig
from warpcrowd.constraint import ViolationMultiplier

wp.config.log_level = wp.LOG_WARNING


def test_dual_step_matches_hand_computed_projected_gradient_ascent():
    m = ViolationMultiplier(ConstraintConfig(violation_rate=0.1, multiplier_lr=2.0, multiplier_max=3.0), "cpu")
    t = torch.tensor
    m.update(t(3.0), t(10.0))            # rate 0.3: 0 + 2 * (0.3 - 0.1) = 0.4
    assert m.state() == pytest.approx(0.4)
    m.update(t(0.0), t(0.0))             # no episode finished: unchanged
    assert m.state() == pytest.approx(0.4)
    m.update(t(0.0), t(4.0))             # rate 0: 0.4 - 0.2 = 0.2
    assert m.state() == pytest.approx(0.2)
    m.update(t(0.0), t(4.0))             # 0.2 - 0.2 = 0 (exactly at the bound)
    m.update(t(0.0), t(4.0))             # would be -0.2: projected onto lambda >= 0
    assert m.state() == 0.0
    for _ in range(5):                   # rate 1: +1.8 per step, capped at multiplier_max
        m.update(t(5.0), t(5.0))
    assert m.state() == pytest.approx(3.0)
    assert m.penalty(torch.tensor([True, False])).tolist() == pytest.approx([-3.0, 0.0])


def test_off_by_default_and_bad_values_name_the_field():
    m = ViolationMultiplier(ConstraintConfig(), "cpu")
    m.update(torch.tensor(5.0), torch.tensor(5.0))
    assert not m.enabled and m.state() == 0.0
    with pytest.raises(ConfigError, match=r"constraint.multiplier_lr=-1.0 is out of range; allowed \[0.0, 1000.0\]"):
        ConstraintConfig(multiplier_lr=-1.0)
    with pytest.raises(ConfigError, match="constraint.normalize_reward must be true or false"):
        ConstraintConfig(normalize_reward=1)
    with pytest.raises(ConfigError, match="constraint.violation_rate"):
        ConstraintConfig(violation_rate=1.5)
    with pytest.raises(ValueError, match="multiplier_max"):
        ViolationMultiplier(ConstraintConfig(multiplier_lr=1.0, multiplier_max=10.0), "cpu").load_state(11.0)


@pytest.mark.parametrize("normalize", [False, True])
def test_violating_step_costs_the_multiplier_and_the_rollout_steps_it(normalize):
    """lambda = 5 before a step in which world 0 of 2 takes 500 N: its reward is lower by 10 (reward.violation)
    + 5 (lambda) than the other world's, or by 15 / (1 + 5) with ``normalize_reward``; the log shows the mean
    multiplier term (-5 / 2), and the dual step from that rollout (1 violation in 1 finished episode) is
    5 + lr (1 - target)."""
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=2, device="cpu", scene=SceneConfig(num_layouts=3),
                          crowd=CrowdConfig(max_pedestrians=4, density_ppm2=0.0),
                          constraint=ConstraintConfig(violation_rate=0.05, multiplier_lr=2.0,
                                                      normalize_reward=normalize))
    cfg.train.num_steps_per_env = 1                      # one step = one rollout: the dual step every step
    e = WarpCrowdEnv(cfg)
    e.constraint.load_state(5.0)
    e._steps = e.max_episode_length                      # past the first episode length (see the next test)
    forge_violations(e, [0])
    _, rew, dones, extras = e.step(torch.zeros(2, 3))
    assert dones.tolist() == [1, 0]
    expected = 15.0 / 6.0 if normalize else 15.0
    assert float(rew[1] - rew[0]) == pytest.approx(expected, abs=0.3 / (6.0 if normalize else 1.0))
    log = extras["log"]
    assert float(log["Reward/violation_multiplier"]) == pytest.approx(-2.5)
    assert float(log["Constraint/multiplier"]) == pytest.approx(5.0 + 2.0 * (1.0 - 0.05))


def test_multiplier_is_saved_and_restored_on_resume(tmp_path):
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
    from train.run import main

    common = ["--num_envs", "4", "--device", "cpu", "--max_pedestrians", "4", "--num_layouts", "3",
              "--num_steps_per_env", "4", "--no_export", "--set", "constraint.multiplier_lr=1.0"]
    assert main(common + ["--max_iterations", "1", "--log_dir", str(tmp_path / "a")]) == 0
    ck = tmp_path / "a" / "model_0.pt"
    saved = torch.load(ck, weights_only=True)
    assert saved["infos"]["constraint_multiplier"] == 0.0      # no episode of 30 s ended within 4 steps
    saved["infos"]["constraint_multiplier"] = 3.5
    torch.save(saved, ck)
    assert main(common + ["--max_iterations", "2", "--resume", str(ck), "--log_dir", str(tmp_path / "b")]) == 0
    resumed = torch.load(tmp_path / "b" / "model_1.pt", weights_only=True)
    assert resumed["infos"]["constraint_multiplier"] == pytest.approx(3.5)   # restored, and no episode ended
    with pytest.raises(ConfigError, match="cpu_workers=1"):
        from warpcrowd.sharded import ShardedEnv
        ShardedEnv(WarpCrowdConfig(num_envs=2, device="cpu", constraint=ConstraintConfig(multiplier_lr=1.0)), 2)


def test_the_dual_step_waits_one_episode_length_after_the_env_starts():
    """In the first 30 s of a fresh env only episodes shorter than that can finish (nearly all violations), so
    their rate says little: a violation then leaves lambda where it is, and the same step later moves it."""
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=2, device="cpu", scene=SceneConfig(num_layouts=3),
                          crowd=CrowdConfig(max_pedestrians=4, density_ppm2=0.0),
                          constraint=ConstraintConfig(violation_rate=0.05, multiplier_lr=2.0))
    cfg.train.num_steps_per_env = 1
    e = WarpCrowdEnv(cfg)
    e.constraint.load_state(5.0)
    forge_violations(e, [0])
    _, _, dones, extras = e.step(torch.zeros(2, 3))
    assert dones.tolist() == [1, 0] and float(extras["log"]["Constraint/multiplier"]) == pytest.approx(5.0)
    e._steps = e.max_episode_length - 1                  # the flush of the step that completes 30 s
    _, _, _, extras = e.step(torch.zeros(2, 3))
    assert float(extras["log"]["Constraint/multiplier"]) == pytest.approx(5.0 + 2.0 * (1.0 - 0.05))
