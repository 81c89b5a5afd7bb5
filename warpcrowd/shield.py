"""Speed and separation monitoring on the robot's own depth cameras: a safety layer between a controller and the drive.

ISO/TS 15066 allows contact (power and force limiting) only below a transient contact speed, and otherwise asks
the robot to keep a separation it can stop within (speed and separation monitoring). ``SeparationShield``
applies both to whatever commands the robot (a policy, a baseline), using only what the robot senses:

1. Obstacles: the points of the depth history (the last K frames of every camera, the frames the policy sees)
   between ``min_height_m`` and ``max_height_m`` above the floor, moved into the robot's current frame by its
   pose at each frame (odometry), so a leg that has slipped under the camera's lowest ray still counts for the
   K - 1 steps it stays in the history.
2. For a commanded planar velocity v and a point at horizontal distance d from the robot's axis (separation
   s = d - R, unit direction n), the speed toward the point is limited:

       v . n  <=  v_allow(s),    v_allow^2 + 2 a T v_allow = v_c^2 + 2 a (s - s_0)^+,    s_0 = v_h (age + T)

   i.e. a robot that keeps v_allow for one control step T (the command holds until the next one) and then brakes
   at a meets the point at no more than v_c: v_c the contact speed power and force limiting allows
   (``contact_speed_mps``; ISO/TS 15066 Annex A: F / sqrt(mu k) = 130 N / sqrt(26 kg x 2857 N/m) = 0.48 m/s),
   a the braking deceleration, v_h a person's speed toward the robot while the point ages (``age``) and during
   the step. The drive is a P loop on velocity (kernels/control.py, gain kp): braking at a it runs a / kp above
   its command, so the command is limited to v_allow - a / kp. tests/test_shield.py drives that loop into a
   wall: 0.35 m/s at the wall from 1.2 m/s (0.68 m/s without the lag term).
3. A commanded direction outside every camera's horizontal field of view is limited to ``blind_speed_mps``.

The command is scaled by the largest factor in [0, 1] that meets every limit; its direction and the yaw
command are kept. With ``mode="slide"`` (after the sliding contact controller of Paez-Granados et al. 2022, which
the paper cites) the excess speed toward the worst point is first taken out of the command, ``SLIDE_PASSES``
times: v <- v - (v . n - v_allow)^+ n. The command keeps its motion along the obstacle, so the robot slides past a
leg instead of braking in front of it; the scaling then meets whatever limit that leaves broken (another point,
a blind direction). Written in torch on the depth history (no new kernel): it is a reduction over the pixels the
policy already reads, runs on either device, and stays outside the CUDA graph of the physics.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from warpcrowd.config import ShieldConfig, WarpCrowdConfig
from warpcrowd.sensors import CameraRig, camera_axes, heading_in_view


def allowed_closing_speed(separation_m: torch.Tensor, contact_speed_mps: float, braking_accel_mps2: float,
                          standoff_m: torch.Tensor | float, reaction_s: float) -> torch.Tensor:
    """The fastest approach v that, held for ``reaction_s`` and then braked at a, arrives at <= v_c:
    the positive root of v^2 + 2 a T v = v_c^2 + 2 a (s - s_0)^+."""
    gap = (separation_m - standoff_m).clamp(min=0.0)
    aT = braking_accel_mps2 * reaction_s
    return torch.sqrt(aT * aT + contact_speed_mps ** 2 + 2.0 * braking_accel_mps2 * gap) - aT


SLIDE_PASSES = 3     # worst points taken out one after another; the scaling after them meets every limit anyway


class SeparationShield:
    """Limits the commanded velocity of every world: scaled, or slid and then scaled (see the module docstring)."""

    def __init__(self, cfg: WarpCrowdConfig, num_worlds: int, device):
        self.cfg: ShieldConfig = cfg.shield
        self.robot_radius_m = float(cfg.robot.radius_m)
        self.step_dt = 1.0 / cfg.physics.control_hz
        self.lag_mps = self.cfg.braking_accel_mps2 / cfg.robot.velocity_kp_per_s   # the P loop's braking lag
        self.max_range_m = float(cfg.camera.max_range_m)
        self.history = int(cfg.camera.history)
        rig = CameraRig(cfg.camera)
        stride = self.cfg.pixel_stride
        rays = rig.pixel_rays_numpy()[::stride, ::stride]              # (h, w, 3): right, up, forward (=1)
        dirs, origins = [], []
        for m in rig.mounts:
            fwd, right, up = camera_axes(m.yaw_offset_rad, m.pitch_down_rad)
            dirs.append(rays[..., :1] * right + rays[..., 1:2] * up + rays[..., 2:3] * fwd)
            origins.append([m.forward_m, m.left_m, m.height_m])
        self._dirs = torch.as_tensor(np.stack(dirs), dtype=torch.float32, device=device)         # (C, h, w, 3)
        self._origins = torch.as_tensor(np.array(origins), dtype=torch.float32, device=device)   # (C, 3)
        self._cam_yaw = torch.as_tensor(rig.yaw_offsets_rad, dtype=torch.float32, device=device)
        self._half_hfov = 0.5 * rig.hfov_rad
        K = self.history
        # age of frame k (0 oldest ... K-1 newest) plus one control step of reaction [s]
        self._age_s = torch.arange(K - 1, -1, -1, dtype=torch.float32, device=device) * self.step_dt + self.step_dt
        self.poses = torch.zeros((num_worlds, K, 3), device=device)    # robot (x, y, yaw) at each frame
        self.last_scale = torch.ones(num_worlds, device=device)
        self.last_active = torch.zeros(num_worlds, dtype=torch.bool, device=device)   # scaled this step

    def observe(self, pose: torch.Tensor, reset_mask: torch.Tensor | None) -> None:
        """Record the robot pose of the frame just rendered (the depth history shifted by one); worlds in
        ``reset_mask`` start a history of copies, like the depth history does."""
        rolled = torch.cat([self.poses[:, 1:], pose[:, None]], 1)
        if reset_mask is not None:
            m = reset_mask.bool()[:, None, None]
            rolled = torch.where(m, pose[:, None].expand_as(rolled), rolled)
        self.poses = rolled

    def obstacle_points(self, depth_5d: torch.Tensor, pose: torch.Tensor):
        """Depth history (N, K, C, H, W), values z / max_range -> obstacle points in the current robot frame
        (N, K*C*h*w, 2), their validity mask and age + T [s] (same shape)."""
        s = self.cfg.pixel_stride
        z = depth_5d[..., ::s, ::s] * self.max_range_m                              # (N, K, C, h, w)
        p = self._origins[None, None, :, None, None, :] + z[..., None] * self._dirs[None, None]   # (..., 3)
        valid = (z > 0.0) & (p[..., 2] >= self.cfg.min_height_m) & (p[..., 2] <= self.cfg.max_height_m)
        # frame k's robot frame -> the current one
        dyaw = self.poses[:, :, 2] - pose[:, None, 2]                               # (N, K)
        c0, s0 = torch.cos(pose[:, 2])[:, None], torch.sin(pose[:, 2])[:, None]
        dx, dy = self.poses[:, :, 0] - pose[:, None, 0], self.poses[:, :, 1] - pose[:, None, 1]
        tx, ty = c0 * dx + s0 * dy, -s0 * dx + c0 * dy                              # (N, K)
        cd, sd = torch.cos(dyaw), torch.sin(dyaw)
        ex = (lambda a: a[:, :, None, None, None])
        x = ex(cd) * p[..., 0] - ex(sd) * p[..., 1] + ex(tx)
        y = ex(sd) * p[..., 0] + ex(cd) * p[..., 1] + ex(ty)
        age = self._age_s[None, :, None, None, None].expand_as(z)
        N = z.shape[0]
        return torch.stack([x, y], -1).reshape(N, -1, 2), valid.reshape(N, -1), age.reshape(N, -1)

    def allowed(self, points: torch.Tensor, age_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(The command's allowed speed toward each point [m/s], negative where it must back away; the points'
        distances from the robot's axis [m])."""
        cfg = self.cfg
        d = torch.linalg.norm(points, dim=-1).clamp(min=1e-6)
        return allowed_closing_speed(d - self.robot_radius_m, cfg.contact_speed_mps, cfg.braking_accel_mps2,
                                     cfg.person_speed_mps * age_s, self.step_dt) - self.lag_mps, d

    def slide(self, cmd_vel_robot: torch.Tensor, points: torch.Tensor, valid: torch.Tensor,
              age_s: torch.Tensor) -> torch.Tensor:
        """The command (N, 2) [m/s, robot frame] with the excess speed toward the worst valid point removed,
        ``SLIDE_PASSES`` times (a new tensor; the limits still need :meth:`scale`)."""
        allowed, d = self.allowed(points, age_s)
        allowed = allowed.clamp(min=0.0)
        n = points / d[..., None]                                                    # unit directions (N, P, 2)
        v = cmd_vel_robot.clone()
        for _ in range(SLIDE_PASSES):
            excess = torch.where(valid, (n * v[:, None, :]).sum(-1) - allowed, torch.full_like(allowed, -math.inf))
            worst, idx = excess.max(dim=1)
            n_worst = torch.gather(n, 1, idx[:, None, None].expand(-1, 1, 2))[:, 0]
            v = v - worst.clamp(min=0.0)[:, None] * n_worst
        return v

    def scale(self, cmd_vel_robot: torch.Tensor, points: torch.Tensor, valid: torch.Tensor,
              age_s: torch.Tensor) -> torch.Tensor:
        """Largest factor in [0, 1] for each command (N, 2) [m/s, robot frame] that meets every limit."""
        cfg = self.cfg
        allowed, d = self.allowed(points, age_s)
        closing = (points * cmd_vel_robot[:, None, :]).sum(-1) / d                   # v . n [m/s]
        ratio = torch.where(valid & (closing > 1e-6), allowed.clamp(min=0.0) / closing.clamp(min=1e-6),
                            torch.full_like(closing, math.inf))
        k = ratio.min(dim=1).values.clamp(max=1.0)
        speed = torch.linalg.norm(cmd_vel_robot, dim=-1)
        heading = torch.atan2(cmd_vel_robot[:, 1], cmd_vel_robot[:, 0])
        blind = ~heading_in_view(heading, self._cam_yaw, self._half_hfov)
        k_blind = (cfg.blind_speed_mps / speed.clamp(min=1e-6)).clamp(max=1.0)
        return torch.where(blind, torch.minimum(k, k_blind), k)

    def apply(self, cmd_vel_world: torch.Tensor, pose: torch.Tensor, depth_5d: torch.Tensor) -> torch.Tensor:
        """Limit ``cmd_vel_world`` (N, 2) in place; returns the speed factors |v_out| / |v_in| (N,) (also kept as
        ``last_scale``, and ``last_active``: the worlds whose command changed by more than 0.1 % of its speed)."""
        c, s = torch.cos(pose[:, 2]), torch.sin(pose[:, 2])
        v = cmd_vel_world
        v_robot = torch.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], -1)
        pts, valid, age = self.obstacle_points(depth_5d, pose)
        if self.cfg.mode == "scale":
            k = self.scale(v_robot, pts, valid, age)
            cmd_vel_world.mul_(k[:, None])
            self.last_scale = k
            self.last_active = k < 0.999
            return k
        slid = self.slide(v_robot, pts, valid, age)
        out = slid * self.scale(slid, pts, valid, age)[:, None]
        speed = torch.linalg.norm(v_robot, dim=-1)
        self.last_scale = torch.where(speed > 1e-9, torch.linalg.norm(out, dim=-1) / speed.clamp(min=1e-9),
                                      torch.ones_like(speed))
        self.last_active = torch.linalg.norm(out - v_robot, dim=-1) > 1e-3 * speed
        cmd_vel_world.copy_(torch.stack([c * out[:, 0] - s * out[:, 1], s * out[:, 0] + c * out[:, 1]], -1))
        return self.last_scale
