"""The separation shield (warpcrowd/shield.py): its speed limit against 1-D kinematics and the robot's own
saturated velocity loop, its obstacle points against planes intersected with a pinhole model written out here,
odometry between frames, blind directions, and the hook in the task (what the drive receives)."""

import math

import numpy as np
import pytest
import torch
import warp as wp

from warpcrowd.config import (CameraConfig, ConfigError, CrowdConfig, SceneConfig, ShieldConfig, WarpCrowdConfig)
from warpcrowd.shield import SeparationShield, allowed_closing_speed

wp.config.log_level = wp.LOG_WARNING

V_C, A, T = 0.45, 1.5, 0.1


def make_shield(num_worlds=1, **shield):
    cfg = WarpCrowdConfig(num_envs=num_worlds, device="cpu", shield=ShieldConfig(enabled=True, **shield))
    return cfg, SeparationShield(cfg, num_worlds, "cpu")


@pytest.mark.parametrize("gap_m", [0.0, 0.2, 0.5, 1.0, 3.0])
def test_allowed_speed_held_one_step_then_braked_arrives_at_the_contact_speed(gap_m):
    v0 = float(allowed_closing_speed(torch.tensor(gap_m), V_C, A, 0.0, T))
    x, v, t, dt = 0.0, v0, 0.0, 1e-5           # explicit integration, independent of the closed form
    while x < gap_m and v > 0.0:
        if t >= T:
            v -= A * dt
        x += v * dt
        t += dt
    if gap_m >= v0 * T:                        # braking starts before the point: arrives at v_c exactly
        assert v == pytest.approx(V_C, abs=2e-3)
    else:                                      # reached within the reaction step: slower than v_c
        assert v0 < V_C and v == pytest.approx(v0)
    # the standoff only shifts the curve
    assert float(allowed_closing_speed(torch.tensor(gap_m + 0.3), V_C, A, 0.3, T)) == pytest.approx(v0)


def test_closed_loop_into_a_wall_with_the_robots_velocity_loop():
    """A robot commanded to 1.2 m/s toward a wall 3 m ahead, the shield between the command and the drive's
    saturated P loop (kernels/control.py: a = clip(kp (v_cmd - v), +-a_max); kp 8 /s, 1.5 m/s^2), the command
    updated at 10 Hz, integrated at 400 Hz: it meets the wall at no more than the contact speed, and without
    the shield at full speed."""
    cfg, sh = make_shield(person_speed_mps=0.0)
    R, kp, a_max = cfg.robot.radius_m, cfg.robot.velocity_kp_per_s, cfg.robot.max_accel_mps2

    def drive(shield_on):
        wall, x, v = 3.0 + R, 0.0, 0.0
        for _ in range(100):                                   # 10 s of control steps
            cmd = torch.tensor([[1.2, 0.0]])
            if shield_on:
                pts = torch.tensor([[[wall - x, 0.0]]])
                cmd = cmd * sh.scale(cmd, pts, torch.ones(1, 1, dtype=torch.bool), torch.full((1, 1), T))[:, None]
            for _ in range(40):
                acc = float(np.clip(kp * (float(cmd[0, 0]) - v), -a_max, a_max))
                v += acc / 400.0
                x += v / 400.0
                if x >= wall - R:
                    return v
        return 0.0

    assert drive(False) == pytest.approx(1.2, abs=0.01)
    impact = drive(True)
    assert 0.1 < impact <= V_C
    sh.lag_mps = 0.0                                           # without the P loop's lag term: too fast
    assert drive(True) > V_C + 0.1


def _pinhole_dirs(cam: CameraConfig, pitch_down_deg: float):
    """(H, W, 3) ray directions in the robot frame (x forward, y left, z up), unit forward component."""
    fx = cam.width_px / (2 * math.tan(math.radians(cam.hfov_deg) / 2))
    fy = cam.height_px / (2 * math.tan(math.radians(cam.vfov_deg) / 2))
    u = (np.arange(cam.width_px) + 0.5 - cam.width_px / 2) / fx
    v = (cam.height_px / 2 - (np.arange(cam.height_px) + 0.5)) / fy
    p = math.radians(pitch_down_deg)
    fwd, up, right = np.array([math.cos(p), 0, -math.sin(p)]), np.array([math.sin(p), 0, math.cos(p)]), np.array([0, -1.0, 0])
    uu, vv = np.meshgrid(u, v)
    return fwd + uu[..., None] * right + vv[..., None] * up


def _depth_of_plane(cam: CameraConfig, hit_t):
    """Normalised z-depth image of the front camera for ray parameters ``hit_t`` (H, W), 0 where invalid."""
    z = np.where((hit_t > cam.min_range_m) & (hit_t < cam.max_range_m), hit_t, 0.0)
    return torch.as_tensor(z / cam.max_range_m, dtype=torch.float32)


def test_wall_points_and_floor_rejection():
    cfg, sh = make_shield(pixel_stride=1)
    cam = cfg.camera
    d = _pinhole_dirs(cam, cam.pitch_down_deg)
    o = np.array([cam.mount_forward_m, 0.0, cam.mount_height_m])
    X = 0.9                                                    # wall x = X in the robot frame
    t_wall = (X - o[0]) / d[..., 0]
    t_floor = np.where(d[..., 2] < 0, -o[2] / np.minimum(d[..., 2], -1e-9), np.inf)
    wall = _depth_of_plane(cam, np.where(t_wall < t_floor, t_wall, t_floor))   # the nearer of wall and floor
    K = cam.history
    sh.observe(torch.zeros(1, 3), torch.ones(1, dtype=torch.bool))
    pts, valid, age = sh.obstacle_points(wall.expand(1, K, 1, -1, -1), torch.zeros(1, 3))
    xs = pts[0][valid[0]]
    assert len(xs) > 0.3 * valid.numel()                       # most of the image is wall above 5 cm
    assert torch.allclose(xs[:, 0], torch.full_like(xs[:, 0], X), atol=1e-4)
    assert sorted(set(np.round(age[0].numpy(), 3))) == pytest.approx([0.1, 0.2, 0.3, 0.4][:K])
    floor = _depth_of_plane(cam, t_floor)                      # no wall: only floor, every point rejected
    _, fvalid, _ = sh.obstacle_points(floor.expand(1, K, 1, -1, -1), torch.zeros(1, 3))
    assert int((floor > 0).sum()) > 0 and not bool(fvalid.any())
    # forward at 1.2 m/s toward it: scaled to the allowed speed at the wall's separation (to 1 %: the nearest
    # sampled ray is half a pixel off the axis), with the oldest frame's standoff v_h (age + T)
    k = sh.scale(torch.tensor([[1.2, 0.0]]), pts, valid, age)
    expect = (float(allowed_closing_speed(torch.tensor(X - cfg.robot.radius_m), V_C, 1.5, 1.0 * 0.4, T))
              - 1.5 / cfg.robot.velocity_kp_per_s) / 1.2
    assert float(k) == pytest.approx(expect, rel=0.01)
    assert float(sh.scale(torch.tensor([[0.0, 0.5]]), pts, valid, age)) < 1.0   # 90 deg: outside the view
    assert float(sh.scale(torch.tensor([[-0.3, 0.0]]), pts, valid, age)) == 1.0  # away, below the blind cap


def test_odometry_moves_old_points_into_the_current_frame():
    cfg, sh = make_shield()
    K = cfg.camera.history
    cam = cfg.camera
    d = _pinhole_dirs(cam, cam.pitch_down_deg)
    t_wall = (2.0 - cam.mount_forward_m) / d[..., 0]
    wall = _depth_of_plane(cam, np.where(t_wall * d[..., 2] + cam.mount_height_m > 0.1, t_wall, 0.0))
    # the robot stood at (0, 0, yaw 0) for the older frames, now at (0.5, 0.2) turned +90 deg: a point 2 m
    # ahead of the old pose is at world (2, y); in the new frame x' = y - 0.2, y' = -(2 - 0.5)
    sh.observe(torch.zeros(1, 3), torch.ones(1, dtype=torch.bool))
    now = torch.tensor([[0.5, 0.2, math.pi / 2]])
    frames = wall.expand(1, K, 1, -1, -1).clone()
    frames[:, -1] = 0.0                                         # the newest frame sees nothing
    sh.observe(now, None)
    pts, valid, _ = sh.obstacle_points(frames, now)
    p = pts[0][valid[0]]
    assert len(p) > 0
    assert torch.allclose(p[:, 1], torch.full_like(p[:, 1], -1.5), atol=1e-4)
    # the same frames with the robot not having moved: the points stay 2 m ahead
    sh.observe(torch.zeros(1, 3), torch.ones(1, dtype=torch.bool))
    pts0, valid0, _ = sh.obstacle_points(frames, torch.zeros(1, 3))
    assert torch.allclose(pts0[0][valid0[0]][:, 0], torch.full((int(valid0.sum()),), 2.0), atol=1e-4)


def test_blind_directions_and_the_rear_camera():
    _, sh = make_shield(num_worlds=3)
    none = torch.zeros(3, 1, 2), torch.zeros(3, 1, dtype=torch.bool), torch.zeros(3, 1)
    cmd = torch.tensor([[1.2, 0.0], [-1.2, 0.0], [0.6, 0.6]])      # ahead, behind, 45 deg left (hfov/2 = 43.5)
    assert sh.scale(cmd, *none).tolist() == pytest.approx([1.0, 0.45 / 1.2, 0.45 / math.hypot(0.6, 0.6)])
    cfg = WarpCrowdConfig(num_envs=3, device="cpu", camera=CameraConfig(extra_cameras=["rear"]),
                          shield=ShieldConfig(enabled=True))
    sh_rear = SeparationShield(cfg, 3, "cpu")
    assert sh_rear.scale(cmd, *none).tolist() == pytest.approx([1.0, 1.0, 0.45 / math.hypot(0.6, 0.6)])


def test_bad_values_name_the_field():
    with pytest.raises(ConfigError, match=r"shield.contact_speed_mps=-0.1 is out of range; allowed \[0.0, 5.0\]"):
        ShieldConfig(contact_speed_mps=-0.1)
    with pytest.raises(ConfigError, match="shield.enabled must be true or false"):
        ShieldConfig(enabled="on")
    with pytest.raises(ConfigError, match="shield.max_height_m=0.5 must be above shield.min_height_m=1.0"):
        ShieldConfig(min_height_m=1.0, max_height_m=0.5)
    with pytest.raises(ConfigError, match="shield.pixel_stride"):
        ShieldConfig(pixel_stride=0)


def test_the_drive_receives_the_shielded_command():
    """In the task: world 0 drives ahead, world 1 backwards (no rear camera: blind, capped at 0.45 m/s);
    the drive's command is what the shield scaled, and the rollout log counts the shielded steps."""
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=2, device="cpu", scene=SceneConfig(num_layouts=3),
                          crowd=CrowdConfig(max_pedestrians=4, density_ppm2=0.0), shield=ShieldConfig(enabled=True))
    cfg.train.num_steps_per_env = 2
    e = WarpCrowdEnv(cfg)
    a = torch.tensor([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])           # full speed; heading +pi = backwards
    for i in range(2):
        _, _, _, extras = e.step(a)
        speed = torch.linalg.norm(wp.to_torch(e.world.cmd_vel), dim=-1)
        assert speed[1] == pytest.approx(0.45, abs=1e-4)
        assert speed[0] == pytest.approx(1.2 * float(e.shield.last_scale[0]), abs=1e-4)
    assert float(extras["log"]["Shield/active"]) >= 0.5
    off = WarpCrowdEnv(WarpCrowdConfig(num_envs=2, device="cpu", scene=SceneConfig(num_layouts=3),
                                       crowd=CrowdConfig(max_pedestrians=4, density_ppm2=0.0)))
    off.step(a)
    assert torch.linalg.norm(wp.to_torch(off.world.cmd_vel), dim=-1).tolist() == pytest.approx([1.2, 1.2], abs=1e-4)
    with pytest.raises(ValueError, match="shield.enabled needs the depth camera"):
        WarpCrowdEnv(cfg, render_depth=False)


def _allowed_toward(sh, dist_m):
    """The command's allowed speed toward a fresh point at dist_m from the axis (one control step of age)."""
    return float(allowed_closing_speed(torch.tensor(dist_m - sh.robot_radius_m), V_C, A, 1.0 * T, T)) - sh.lag_mps


def test_slide_keeps_the_motion_along_a_leg_and_takes_out_the_closing_part():
    """A leg 0.6 m ahead, the command 1.0 m/s ahead and 0.5 m/s left: scaling shrinks both parts, sliding takes
    the forward part down to the allowed speed (written out here from the closed form) and keeps the 0.5 m/s left."""
    _, sh = make_shield()
    pts, valid, age = torch.tensor([[[0.6, 0.0]]]), torch.ones(1, 1, dtype=torch.bool), torch.full((1, 1), T)
    cmd = torch.tensor([[1.0, 0.5]])
    a = _allowed_toward(sh, 0.6)
    assert 0.2 < a < 0.8
    slid = sh.slide(cmd, pts, valid, age)
    assert slid[0].tolist() == pytest.approx([a, 0.5], abs=1e-5)
    assert float(sh.scale(slid, pts, valid, age)) == pytest.approx(1.0)       # nothing left to scale (in view)
    k = float(sh.scale(cmd, pts, valid, age))
    assert k == pytest.approx(a / 1.0, abs=1e-5)                               # scaling: 0.5 k to the left
    # head-on the two agree; a point behind the motion, or an invalid one, changes nothing
    head_on = torch.tensor([[1.0, 0.0]])
    assert sh.slide(head_on, pts, valid, age)[0].tolist() == pytest.approx([a, 0.0], abs=1e-5)
    assert sh.slide(cmd, -pts, valid, age)[0].tolist() == pytest.approx([1.0, 0.5])
    assert sh.slide(cmd, pts, ~valid, age)[0].tolist() == pytest.approx([1.0, 0.5])


def test_slide_then_scale_meets_every_limit():
    """Random crowds of points and random commands: after slide and scale every valid point's closing speed is
    within its limit, as after scale alone; and sliding keeps at least as much speed as scaling where one point
    binds."""
    torch.manual_seed(0)
    _, sh = make_shield(num_worlds=64)
    N, P = 64, 12
    ang = torch.rand(N, P) * 2 * math.pi
    r = 0.35 + 2.0 * torch.rand(N, P)
    pts = torch.stack([r * torch.cos(ang), r * torch.sin(ang)], -1)
    valid = torch.rand(N, P) < 0.8
    age = T * (1 + torch.randint(0, 4, (N, P)).float())
    cmd = (torch.rand(N, 2) * 2 - 1) * 1.2
    out = sh.slide(cmd, pts, valid, age)
    out = out * sh.scale(out, pts, valid, age)[:, None]
    allowed, d = sh.allowed(pts, age)
    closing = (pts * out[:, None, :]).sum(-1) / d
    assert bool(((closing <= allowed.clamp(min=0.0) + 1e-5) | ~valid).all())
    one = torch.tensor([[[0.8, 0.0]]]).expand(N, 1, 2)
    ones, age1 = torch.ones(N, 1, dtype=torch.bool), torch.full((N, 1), T)
    fwd = cmd.abs() * torch.tensor([1.0, 0.3])                      # ahead, a little left: in view
    slid = sh.slide(fwd, one, ones, age1)
    slid = slid * sh.scale(slid, one, ones, age1)[:, None]
    scaled = fwd * sh.scale(fwd, one, ones, age1)[:, None]
    assert bool((torch.linalg.norm(slid, dim=-1) >= torch.linalg.norm(scaled, dim=-1) - 1e-6).all())


def test_mode_is_checked_and_the_drive_receives_the_slid_command():
    with pytest.raises(ConfigError, match=r"shield.mode='brake' is unknown; allowed \['scale', 'slide'\]"):
        ShieldConfig(mode="brake")
    from warpcrowd.task import WarpCrowdEnv

    cfg = WarpCrowdConfig(num_envs=2, device="cpu", scene=SceneConfig(num_layouts=3),
                          crowd=CrowdConfig(max_pedestrians=4, density_ppm2=0.0),
                          shield=ShieldConfig(enabled=True, mode="slide"))
    e = WarpCrowdEnv(cfg)
    a = torch.tensor([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])           # full speed; heading +pi = backwards (blind)
    e.step(a)
    speed = torch.linalg.norm(wp.to_torch(e.world.cmd_vel), dim=-1)
    assert float(speed[1]) == pytest.approx(0.45, abs=1e-4)
    assert float(speed[0]) == pytest.approx(1.2 * float(e.shield.last_scale[0]), abs=1e-4)
