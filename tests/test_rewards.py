"""The approach reward term: the robot's own speed into a person within reach, against hand-computed cases."""

import math

import pytest
import torch

from warpcrowd import rewards
from warpcrowd.config import ConfigError, RewardConfig

CONTACT_M = 0.5   # robot radius 0.3 + person footprint 0.2: centres this far apart touch


def closing(robot_vel, people, active=None):
    ped = torch.tensor([people], dtype=torch.float32)
    act = torch.ones(ped.shape[:2], dtype=torch.bool) if active is None else torch.tensor([active])
    return float(rewards.closing_speed(torch.zeros(1, 2), torch.tensor([robot_vel], dtype=torch.float32), ped, act,
                                       CONTACT_M)[0])


def test_closing_speed_hand_computed():
    assert closing((1.0, 0.0), [(0.6, 0.0)]) == pytest.approx(1.0)                    # head on, 0.1 m gap
    assert closing((1.0, 0.0), [(0.4, 0.4)]) == pytest.approx(math.sqrt(0.5), rel=1e-5)  # 45 deg off the heading
    assert closing((1.0, 0.0), [(-0.6, 0.0)]) == 0.0                                  # driving away from it
    assert closing((1.0, 0.0), [(0.0, 0.6)]) == pytest.approx(0.0, abs=1e-7)          # passing alongside
    assert closing((1.0, 0.0), [(0.81, 0.0)]) == 0.0                                  # gap 0.31 m > 0.3 m
    assert closing((1.0, 0.0), [(0.6, 0.0)], active=[False]) == 0.0                   # a parked slot
    # the fastest approach among those within reach counts, not the nearest person
    assert closing((1.0, 0.0), [(0.0, -0.55), (0.7, 0.0), (-0.6, 0.1)]) == pytest.approx(1.0)
    assert closing((0.0, 0.0), [(0.6, 0.0)]) == 0.0                                   # standing still


def test_approach_term_is_the_excess_over_the_safe_speed():
    ctx = rewards.StepContext(*(torch.zeros(3) for _ in range(5)), torch.zeros(3, 3), torch.zeros(3, 3),
                              closing_speed_mps=torch.tensor([0.0, 0.3, 1.0]))
    cfg = RewardConfig(**{f: 0.0 for f in ("progress", "path_deviation", "disturbance", "violation", "goal",
                                           "time", "action_rate")}, approach=-2.0)
    total, terms = rewards.compute(cfg, ctx)
    assert list(terms) == ["approach"]
    torch.testing.assert_close(total, torch.tensor([0.0, 0.0, -2.0 * (1.0 - rewards.APPROACH_SAFE_SPEED_MPS)]))


def test_approach_scale_must_be_a_penalty():
    with pytest.raises(ConfigError, match="reward.approach"):
        RewardConfig(approach=1.0).validate()
