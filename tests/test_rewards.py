"""The approach, collision-course and blind-motion reward terms, against hand-computed cases, a brute-force time
sampling of straight-line motion and the evaluation's blind_motion."""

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


def only_term(name, scale, **ctx_fields):
    """rewards.compute over three worlds with every other term switched off; ``ctx_fields`` (N=3 tensors) fill the
    term's optional StepContext input."""
    ctx_fields = {"behind_furthest_m": torch.zeros(3), **ctx_fields}
    ctx = rewards.StepContext(*(torch.zeros(3) for _ in range(5)), torch.zeros(3, 3), torch.zeros(3, 3), **ctx_fields)
    cfg = RewardConfig(**{**{f: 0.0 for f in ("progress", "behind_furthest", "path_deviation", "disturbance",
                                              "violation", "goal", "time", "action_rate")}, name: scale})
    total, terms = rewards.compute(cfg, ctx)
    assert list(terms) == [name]
    return total


def test_behind_furthest_charges_the_deficit_metre_for_metre():
    """rewards.behind_furthest at its default scale: 0.5 a step for one path point (0.25 m) behind, hand-computed."""
    assert RewardConfig().behind_furthest == -2.0
    total = only_term("behind_furthest", RewardConfig().behind_furthest,
                      behind_furthest_m=torch.tensor([0.0, 0.25, 1.0]))
    torch.testing.assert_close(total, torch.tensor([0.0, -0.5, -2.0]))


def test_approach_term_is_the_excess_over_the_safe_speed():
    total = only_term("approach", -2.0, closing_speed_mps=torch.tensor([0.0, 0.3, 1.0]))
    torch.testing.assert_close(total, torch.tensor([0.0, 0.0, -2.0 * (1.0 - rewards.APPROACH_SAFE_SPEED_MPS)]))


def test_approach_scale_must_be_a_penalty():
    with pytest.raises(ConfigError, match="reward.approach"):
        RewardConfig(approach=1.0).validate()


def course(robot_vel, people, vels, active=None, robot_xy=(0.0, 0.0)):
    ped = torch.tensor([people], dtype=torch.float32)
    act = torch.ones(ped.shape[:2], dtype=torch.bool) if active is None else torch.tensor([active])
    return float(rewards.collision_course_speed(torch.tensor([robot_xy]), torch.tensor([robot_vel]), ped,
                                                torch.tensor([vels], dtype=torch.float32), act, CONTACT_M)[0])


def test_collision_course_speed_hand_computed():
    # a walker 1.0 m ahead walking at the standing robot at 1 m/s: centres 0.5 m apart (touching) after 0.5 s
    assert course((0.0, 0.0), [(1.0, 0.0)], [(-1.0, 0.0)]) == pytest.approx(1.0)
    # 1.4 m ahead: touches after 0.9 s, inside the 1 s horizon; 1.6 m ahead: after 1.1 s, beyond it
    assert course((0.0, 0.0), [(1.4, 0.0)], [(-1.0, 0.0)]) == pytest.approx(1.0)
    assert course((0.0, 0.0), [(1.6, 0.0)], [(-1.0, 0.0)]) == 0.0
    # the same relative motion made by the robot (driving at a standing person) costs the same
    assert course((1.0, 0.0), [(1.0, 0.0)], [(0.0, 0.0)]) == pytest.approx(1.0)
    # passing 0.6 m to the side: closing along the line of centres, but never touching
    assert course((0.0, 0.0), [(1.0, 0.6)], [(-1.0, 0.0)]) == 0.0
    # the robot steps aside at 1 m/s: the closest approach is at t* = 0.5 s, (0.5, 0.5) away, 0.71 m > 0.5 m
    assert course((0.0, -1.0), [(1.0, 0.0)], [(-1.0, 0.0)]) == 0.0
    # at an angle: walker at (0.8, 0.6) heading straight at the robot at 1 m/s, closing at 1 m/s
    assert course((0.0, 0.0), [(0.8, 0.6)], [(-0.8, -0.6)]) == pytest.approx(1.0, rel=1e-5)
    # a slower closing seen off the line of centres: walker at (1, 0.3) walking -x at 1 m/s crosses within 0.3 m;
    # closing speed = -(r . v) / |r| = 1 / sqrt(1.09)
    assert course((0.0, 0.0), [(1.0, 0.3)], [(-1.0, 0.0)]) == pytest.approx(1.0 / math.sqrt(1.09), rel=1e-5)
    assert course((0.0, 0.0), [(1.0, 0.0)], [(1.0, 0.0)]) == 0.0                       # walking away
    assert course((0.0, 0.0), [(1.0, 0.0)], [(-1.0, 0.0)], active=[False]) == 0.0     # a parked slot
    assert course((0.0, 0.0), [(1.0, 0.0)], [(0.0, 0.0)]) == 0.0                       # nobody moves
    # only those on course count, the fastest of them: the slow walker 0.9 m ahead (touching after 0.8 s), not
    # the faster ones passing 1.0 m and 1.5 m to the side; the robot's own position is subtracted
    assert course((0.0, 0.0), [(2.9, 1.0), (2.0, 2.0), (3.0, 2.5)], [(-0.5, 0.0), (-1.5, 0.0), (-2.0, 0.0)],
                  robot_xy=(2.0, 1.0)) == pytest.approx(0.5)
    # and of two on course the faster: add one 0.2 m away (already touching) closing at 1.5 m/s
    assert course((0.0, 0.0), [(2.9, 1.0), (2.2, 1.0)], [(-0.5, 0.0), (-1.5, 0.0)],
                  robot_xy=(2.0, 1.0)) == pytest.approx(1.5)


def test_collision_course_agrees_with_time_sampled_straight_lines():
    """A second implementation: step both straight-line motions in 1 ms over the horizon and look for a touch."""
    import numpy as np
    g = torch.Generator().manual_seed(1)
    n, p = 400, 3
    ped = torch.rand((n, p, 2), generator=g) * 4.0 - 2.0
    ped_v = torch.rand((n, p, 2), generator=g) * 3.0 - 1.5
    rob_v = torch.rand((n, 2), generator=g) * 2.4 - 1.2
    got = rewards.collision_course_speed(torch.zeros(n, 2), rob_v, ped, ped_v, torch.ones(n, p, dtype=torch.bool),
                                         CONTACT_M).numpy()
    t = np.linspace(0.0, rewards.COLLISION_HORIZON_S, 1001)
    rel = ped.numpy()[:, :, None, :] + (ped_v - rob_v[:, None, :]).numpy()[:, :, None, :] * t[None, None, :, None]
    dmin = np.linalg.norm(rel, axis=-1).min(-1)                                           # (n, p)
    r0, v0 = ped.numpy(), (ped_v - rob_v[:, None, :]).numpy()
    closing = -(r0 * v0).sum(-1) / np.linalg.norm(r0, axis=-1)
    touch = (dmin < CONTACT_M) & (closing > 0)
    expect = np.where(touch, closing, 0.0).max(-1)
    near_edge = (np.abs(dmin - CONTACT_M) < 2e-3).any(-1)                               # the sampling's tolerance
    assert (expect[~near_edge] > 0).sum() > 40 and (expect[~near_edge] == 0).sum() > 40  # both kinds occur
    np.testing.assert_allclose(got[~near_edge], expect[~near_edge], rtol=1e-4, atol=1e-5)


def test_collision_course_term_is_the_excess_over_the_safe_speed():
    total = only_term("collision_course", -1.5, collision_course_mps=torch.tensor([0.0, 0.3, 1.0]))
    torch.testing.assert_close(total, torch.tensor([0.0, 0.0, -1.5 * (1.0 - rewards.APPROACH_SAFE_SPEED_MPS)]))
    with pytest.raises(ConfigError, match="reward.collision_course"):
        RewardConfig(collision_course=0.5).validate()


HALF_HFOV = math.radians(87.0) / 2    # the default camera's half angle


def blind(vel, yaw, cam_yaws=(0.0,)):
    return rewards.blind_speed(torch.tensor([vel], dtype=torch.float32), torch.tensor([yaw]),
                               torch.tensor(cam_yaws), HALF_HFOV)[0].item()


def test_blind_speed_hand_computed():
    assert blind((1.0, 0.0), 0.0) == 0.0                                  # straight ahead: seen
    assert blind((0.0, -0.5), 0.0) == pytest.approx(0.5)                  # sideways right: not seen
    d = math.radians(43.0)                                                # just inside / outside the 43.5 deg edge
    assert blind((math.cos(d), -math.sin(d)), 0.0) == 0.0
    d = math.radians(44.0)
    assert blind((math.cos(d), -math.sin(d)), 0.0) == pytest.approx(1.0, rel=1e-6)
    assert blind((0.0, 0.8), math.pi / 2) == 0.0                          # facing +y, driving +y: seen
    assert blind((0.8, 0.0), math.pi / 2) == pytest.approx(0.8)           # facing +y, driving +x: its right side
    assert blind((-0.6, 0.0), math.pi) == 0.0                             # yaw wraps: facing -x, driving -x
    assert blind((-0.6, 0.0), 0.0, cam_yaws=(0.0, math.pi)) == 0.0        # a rear camera sees backwards
    assert blind((0.0, 0.0), 0.0) == 0.0                                  # standing still


def test_blind_speed_agrees_with_the_evaluations_blind_motion():
    """The reward and the evaluation's blind_motion_rate (numpy, evaluation.blind_motion) judge the same steps."""
    from warpcrowd.config import CameraConfig
    from warpcrowd.evaluation import blind_motion
    from warpcrowd.sensors import CameraRig
    g = torch.Generator().manual_seed(0)
    vel = torch.rand((500, 2), generator=g) * 2.0 - 1.0
    yaw = torch.rand(500, generator=g) * 10.0 - 5.0
    rig = CameraRig(CameraConfig())
    speed = rewards.blind_speed(vel, yaw, torch.tensor(rig.yaw_offsets_rad), 0.5 * rig.hfov_rad)
    moving_blind = blind_motion(vel.numpy(), yaw.numpy(), rig, min_speed_mps=rewards.BLIND_SAFE_SPEED_MPS)
    assert moving_blind.sum() > 50 and (~moving_blind).sum() > 50         # both kinds of step occur
    assert ((speed > rewards.BLIND_SAFE_SPEED_MPS).numpy() == moving_blind).all()


def test_blind_motion_term_is_the_excess_over_the_safe_speed():
    total = only_term("blind_motion", -0.5, blind_speed_mps=torch.tensor([0.0, 0.2, 1.0]))
    torch.testing.assert_close(total, torch.tensor([0.0, 0.0, -0.5 * (1.0 - rewards.BLIND_SAFE_SPEED_MPS)]))
    with pytest.raises(ConfigError, match="reward.blind_motion"):
        RewardConfig(blind_motion=0.5).validate()


def test_path_deviation_counts_the_distance_beyond_the_tolerance():
    """rewards.path_deviation: zero within task.path_tolerance_m of the path, then metre for metre (hand-computed)."""
    from warpcrowd.config import TaskConfig

    dist = torch.tensor([0.0, 0.3, 0.9])

    def cost(**tol):
        z = torch.zeros(3)
        ctx = rewards.StepContext(z, dist, z, z.bool(), z.bool(), torch.zeros(3, 3), torch.zeros(3, 3), z, **tol)
        cfg = RewardConfig(**{f: 0.0 for f in ("progress", "behind_furthest", "disturbance", "violation", "goal",
                                               "time", "action_rate")}, path_deviation=-1.0)
        return rewards.compute(cfg, ctx)[0]

    torch.testing.assert_close(cost(), torch.tensor([0.0, 0.0, -0.4]))               # the default 0.5 m
    assert TaskConfig().path_tolerance_m == 0.5
    torch.testing.assert_close(cost(path_tolerance_m=0.2), torch.tensor([0.0, -0.1, -0.7]))
    torch.testing.assert_close(cost(path_tolerance_m=0.0), -dist)


def test_path_tolerance_is_validated_by_name():
    from warpcrowd.config import TaskConfig

    with pytest.raises(ConfigError, match="task.path_tolerance_m"):
        TaskConfig(path_tolerance_m=-0.1).validate()
