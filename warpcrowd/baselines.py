"""Reference controllers for the evaluation protocol: ``follow``, ``freeze`` and ``social_force``.

Each is built by :func:`make_baseline` from a live :class:`~warpcrowd.task.WarpCrowdEnv` and is a callable
``policy(obs: TensorDict) -> actions (N, 3)`` in [-1, 1], computed in torch on the env's device from the
env's state (``env.robot_pose()``, ``env.pedestrian_state()``, the cached A* paths of ``env.episodes``
and the box slots of ``env.world``); ``obs`` itself is not read. No host synchronisation, no loop over
worlds or people.

Actions follow ``kernels/control.py``: for a desired world-frame velocity of speed ``v`` [m/s] and heading
``theta_d`` [rad], with robot yaw ``psi`` and top speed ``v_max``::

    a0 = 2 v / v_max - 1            (speed: -1 = stop, +1 = v_max)
    a1 = wrap(theta_d - psi) / pi   (motion heading relative to the body / camera heading)
    a2 = clip(wrap(theta_d - psi) / (pi / 4), -1, 1)   (turn the camera toward the motion)

Controllers (all steer toward a pure-pursuit target ``LOOKAHEAD_M`` ahead of the robot's projection on the
episode's A* path, which was planned on the empty map; with ``task.lane_offset_m`` the path the robot is given,
``planner.PathGeometry``, runs that far to the crowd's side of it):

* ``follow``: the pure path follower; drives at ``CRUISE_SPEED_MPS`` and ignores people.
* ``freeze``: ``follow``, but commands a stop (v = 0) whenever any person's footprint (a disc of
  ``PED_FOOTPRINT_RADIUS_M``) is within ``FREEZE_DISTANCE_M`` of the robot's rim (surface to surface) and
  its centre lies within +-``FREEZE_CONE_DEG`` of the direction of travel (toward the pursuit target).
* ``social_force``: the robot moves like one more pedestrian of the crowd's social force model
  (``kernels/crowd.py``, parameters from ``CrowdConfig``): goal attraction ``(v0 e - v) / tau`` toward the
  pursuit target with ``v0 = CRUISE_SPEED_MPS``, exponential repulsion ``A exp((r_ij - d_ij) / B)`` plus the
  body force ``k max(r_ij - d_ij, 0)`` from every person within 3 m (with the same anisotropy ``lambda``),
  and ``A_w exp((R - d_w) / B_w) + k max(R - d_w, 0)`` from every box within 2 m; forces in newtons for a
  body of the pedestrians' mass, capped at ``max_drive_force_N`` like theirs. ``r_ij`` = robot radius +
  person footprint radius. The commanded velocity is ``v + a / k_p`` (``k_p`` = the robot's velocity gain),
  so that the velocity PD reproduces the social-force acceleration ``a`` (up to the drive's saturation);
  its magnitude is capped at the robot's top speed.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import warp as wp
from tensordict import TensorDict

from warpcrowd.planner import PathGeometry
from warpcrowd.world import PED_FOOTPRINT_RADIUS_M

CRUISE_SPEED_MPS = 0.8        # below the robot's 1.2 m/s top speed and a pedestrian's 1.34 m/s
LOOKAHEAD_M = 0.6             # pure-pursuit distance along the path [m]
FREEZE_DISTANCE_M = 1.0       # stop when a person is this close (rim to footprint) ...
FREEZE_CONE_DEG = 45.0        # ... within this half-angle of the direction of travel
SF_PEOPLE_RANGE_M = 3.0       # same cut-offs as kernels/crowd.py
SF_WALL_RANGE_M = 2.0
# dwa: candidate speeds [m/s] x headings around the pursuit direction, rolled out over the horizon
DWA_SPEEDS_MPS = (0.3, 0.6, 0.9, 1.2)
DWA_HEADINGS = 16
DWA_HORIZON_S = 1.5
DWA_STEPS = 10                # rollout points over the horizon
DWA_MARGIN_M = 0.4            # clearance (rim to footprint) below which a predicted pass costs
DWA_WALL_MARGIN_M = 0.1
DWA_URGENCY_S = 0.5           # a predicted touch at t costs 1 / (1 + t / this)
DWA_PEOPLE_WEIGHT = 4.0       # [m of progress] traded for one unit of people cost
DWA_WALL_WEIGHT = 4.0


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Wrap to [-pi, pi) (same formula as ``kernels.geometry.wrap_angle``)."""
    return a - 2.0 * math.pi * torch.floor((a + math.pi) / (2.0 * math.pi))


def velocity_to_actions(speed: torch.Tensor, heading: torch.Tensor, yaw: torch.Tensor, v_max: float) -> torch.Tensor:
    """Actions (N, 3) for desired speed [m/s] and world heading [rad] (see the module docstring)."""
    rel = wrap_angle(heading - yaw)
    a0 = (2.0 * speed / v_max - 1.0).clamp(-1.0, 1.0)
    a1 = (rel / math.pi).clamp(-1.0, 1.0)
    a2 = (rel / (0.25 * math.pi)).clamp(-1.0, 1.0)
    return torch.stack([a0, a1, a2], dim=1)


def box_signed_distance(xy: torch.Tensor, box_pose: torch.Tensor, box_half: torch.Tensor):
    """Signed distance [m] (N, K, B) from points ``xy`` (N, K, 2) to every box footprint of their world (the
    oriented rectangles ``box_pose`` (N, B, 3) = cx, cy, yaw and ``box_half`` (N, B, 3) = hx, hy, hz; hx <= 0
    marks an empty slot, whose distance is meaningless), negative inside; and the world-frame outward normal
    (nx, ny) (N, K, B) each: away from the closest point outside, along the axis of least penetration inside."""
    bp, bh = box_pose[:, None], box_half[:, None]
    cs, sn = torch.cos(bp[..., 2]), torch.sin(bp[..., 2])
    dx, dy = xy[..., 0, None] - bp[..., 0], xy[..., 1, None] - bp[..., 1]
    lx, ly = cs * dx + sn * dy, -sn * dx + cs * dy
    hx, hy = bh[..., 0], bh[..., 1]
    qx, qy = torch.maximum(torch.minimum(lx, hx), -hx), torch.maximum(torch.minimum(ly, hy), -hy)
    ex, ey = lx - qx, ly - qy
    outside = torch.sqrt(ex * ex + ey * ey)
    ax, ay = lx.abs() - hx, ly.abs() - hy
    inside = torch.minimum(torch.maximum(ax, ay), torch.zeros_like(ax))
    sd = torch.where(outside > 0, outside, inside)
    nlx = torch.where(outside > 1e-6, ex / outside.clamp(min=1e-6),
                      torch.where(ax > ay, torch.sign(lx), torch.zeros_like(lx)))
    nly = torch.where(outside > 1e-6, ey / outside.clamp(min=1e-6),
                      torch.where(ax > ay, torch.zeros_like(ly), torch.sign(ly)))
    return sd, (cs * nlx - sn * nly, sn * nlx + cs * nly)


class _PathFollower:
    """Shared pieces: the pursuit target and heading of every world."""

    name = ""                 # the baseline's name in BASELINES / --baseline (set by each subclass)

    def __init__(self, env, cruise_speed_mps: float = CRUISE_SPEED_MPS, lookahead_m: float = LOOKAHEAD_M):
        _check_param(self.name, "cruise_speed_mps", cruise_speed_mps, 0.0, 5.0)
        _check_param(self.name, "lookahead_m", lookahead_m, 0.05, 10.0)
        self.env = env
        # the env's own (the task's path tables: the imitation labeller runs inside a training env); a new one
        # for an env that has none
        self.geom = getattr(env, "path_geometry", None) or PathGeometry(env)
        self.v_max = float(env.cfg.robot.max_speed_mps)
        self.cruise = min(float(cruise_speed_mps), self.v_max)
        self.lookahead = float(lookahead_m)
        self.robot_radius = float(env.cfg.robot.radius_m)

    def target(self):
        pose, vel = self.env.robot_pose()
        rows = self.geom.rows()
        s, _ = self.geom.project(pose[:, :2], rows)
        tgt = self.geom.point_at(rows, (s + self.lookahead)[:, None])[:, 0]
        d = tgt - pose[:, :2]
        heading = torch.atan2(d[:, 1], d[:, 0])
        return pose, vel, heading, d


class FollowBaseline(_PathFollower):
    """Pure A* path follower at cruise speed, blind to people."""

    name = "follow"

    def __call__(self, obs: TensorDict | None = None) -> torch.Tensor:
        pose, _, heading, _ = self.target()
        speed = torch.full_like(heading, self.cruise)
        return velocity_to_actions(speed, heading, pose[:, 2], self.v_max)


class FreezeBaseline(_PathFollower):
    """Path follower that stops while anyone is within ``FREEZE_DISTANCE_M`` in the +-45 deg travel cone."""

    name = "freeze"

    def __init__(self, env, safety_distance_m: float = FREEZE_DISTANCE_M, cone_deg: float = FREEZE_CONE_DEG, **kw):
        super().__init__(env, **kw)
        _check_param(self.name, "safety_distance_m", safety_distance_m, 0.0, 10.0)
        _check_param(self.name, "cone_deg", cone_deg, 0.0, 180.0)
        self.safety = float(safety_distance_m)
        self.cos_cone = math.cos(math.radians(cone_deg))

    def blocked(self, pose: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
        """(N,) bool: a person in the cone closer than the safety distance (rim to footprint)."""
        pxy, _, active = self.env.pedestrian_state()
        rel = pxy - pose[:, None, :2]
        dist = torch.linalg.norm(rel, dim=-1)
        surface = dist - self.robot_radius - PED_FOOTPRINT_RADIUS_M
        u = torch.stack([torch.cos(heading), torch.sin(heading)], -1)[:, None, :]
        cos_b = (rel * u).sum(-1) / dist.clamp(min=1e-6)
        return (active & (surface < self.safety) & (cos_b >= self.cos_cone)).any(dim=1)

    def __call__(self, obs: TensorDict | None = None) -> torch.Tensor:
        pose, _, heading, _ = self.target()
        stop = self.blocked(pose, heading)
        speed = torch.where(stop, torch.zeros_like(heading), torch.full_like(heading, self.cruise))
        return velocity_to_actions(speed, heading, pose[:, 2], self.v_max)


class SocialForceBaseline(_PathFollower):
    """The robot as one more pedestrian of the social force model (see the module docstring)."""

    name = "social_force"

    def __init__(self, env, **kw):
        super().__init__(env, **kw)
        c = env.cfg.crowd
        self.tau = float(c.relaxation_time_s)
        self.A, self.B = float(c.repulsion_strength_N), float(c.repulsion_range_m)
        self.A_w, self.B_w = float(c.wall_repulsion_strength_N), float(c.wall_repulsion_range_m)
        self.k_body = float(c.body_force_N_per_m)
        self.lam = float(c.anisotropy)
        self.max_force = float(c.max_drive_force_N)
        self.mass = float(env.cfg.pedestrian.mass_kg)
        self.kp = float(env.cfg.robot.velocity_kp_per_s)
        self.box_pose = wp.to_torch(env.world.box_pose)      # (N, B, 3) cx, cy, yaw
        self.box_half = wp.to_torch(env.world.box_half)      # (N, B, 3) hx, hy, hz (hx <= 0: empty slot)

    def force(self, pose, vel, e):
        """Social force [N] (N, 2) on a pedestrian-like body at the robot's place heading along ``e``."""
        xy, v = pose[:, :2], vel[:, :2]
        f = (e * self.cruise - v) * (self.mass / self.tau)
        # people
        pxy, _, active = self.env.pedestrian_state()
        dvec = xy[:, None, :] - pxy
        d = torch.linalg.norm(dvec, dim=-1)
        use = active & (d < SF_PEOPLE_RANGE_M) & (d > 1e-6)
        n = dvec / d.clamp(min=1e-6)[..., None]
        overlap = self.robot_radius + PED_FOOTPRINT_RADIUS_M - d
        mag = self.A * torch.exp(overlap / self.B) + self.k_body * overlap.clamp(min=0.0)
        w = self.lam + (1.0 - self.lam) * 0.5 * (1.0 - (e[:, None, :] * n).sum(-1))
        f = f + torch.where(use[..., None], n * (mag * w)[..., None], torch.zeros_like(n)).sum(1)
        # static boxes
        sd, (nwx, nwy) = box_signed_distance(xy[:, None, :], self.box_pose, self.box_half)
        sd, nwx, nwy = sd[:, 0], nwx[:, 0], nwy[:, 0]
        hx = self.box_half[..., 0]
        ov = self.robot_radius - sd
        magw = self.A_w * torch.exp(ov / self.B_w) + self.k_body * ov.clamp(min=0.0)
        usew = (hx > 0) & (sd < SF_WALL_RANGE_M)
        magw = torch.where(usew, magw, torch.zeros_like(magw))
        f = f + torch.stack([(nwx * magw).sum(1), (nwy * magw).sum(1)], -1)
        fm = torch.linalg.norm(f, dim=-1, keepdim=True)
        return f * torch.where(fm > self.max_force, self.max_force / fm.clamp(min=1e-9), torch.ones_like(fm))

    def __call__(self, obs: TensorDict | None = None) -> torch.Tensor:
        pose, vel, heading, d = self.target()
        e = d / torch.linalg.norm(d, dim=-1, keepdim=True).clamp(min=1e-6)
        acc = self.force(pose, vel, e) / self.mass
        vd = vel[:, :2] + acc / self.kp
        speed = torch.linalg.norm(vd, dim=-1)
        vd = vd * torch.where(speed > self.v_max, self.v_max / speed.clamp(min=1e-9), torch.ones_like(speed))[:, None]
        speed = speed.clamp(max=self.v_max)
        theta = torch.where(speed > 1e-4, torch.atan2(vd[:, 1], vd[:, 0]), heading)
        return velocity_to_actions(speed, theta, pose[:, 2], self.v_max)


class DWABaseline(_PathFollower):
    """Sampling-based local planner with constant-velocity prediction of every person (privileged).

    The dynamic window approach (Fox, Burgard & Thrun 1997) with people as moving obstacles: each control
    step, ``DWA_SPEEDS_MPS`` x ``DWA_HEADINGS`` candidate velocities (plus standing still) are rolled out for
    ``DWA_HORIZON_S``, the robot reaching each at its drive's acceleration limit and every person keeping the
    velocity it has now; the candidate with the best progress toward the pursuit target, less a cost for
    coming within ``DWA_MARGIN_M`` of anyone (rim to footprint, larger the sooner and the closer) or of a
    box, is commanded. It knows every person's position *and velocity*, including those behind it and
    those no camera sees: not a deployable controller, but a bound on what avoiding people who walk in
    straight lines can buy in this crowd.

    ``inattentive_margin_m`` (off by default) also tells it who ignores the robot (the crowd model's inattentive
    flag, as the ``attention`` observation group): their clearance is this instead of ``margin_m``. An oracle
    no sensor here has, for asking whether knowing who will not give way helps a planner that already knows
    where everyone is and where they walk.
    """

    name = "dwa"

    def __init__(self, env, speeds_mps=DWA_SPEEDS_MPS, headings: int = DWA_HEADINGS, horizon_s: float = DWA_HORIZON_S,
                 margin_m: float = DWA_MARGIN_M, urgency_s: float = DWA_URGENCY_S,
                 people_weight: float = DWA_PEOPLE_WEIGHT, inattentive_margin_m: float | None = None, **kw):
        super().__init__(env, **kw)
        _check_param(self.name, "headings", headings, 1, 360)
        _check_param(self.name, "horizon_s", horizon_s, 0.1, 10.0)
        _check_param(self.name, "margin_m", margin_m, 0.01, 5.0)
        if inattentive_margin_m is not None:
            _check_param(self.name, "inattentive_margin_m", inattentive_margin_m, 0.01, 5.0)
        self.inattentive_margin = None if inattentive_margin_m is None else float(inattentive_margin_m)
        _check_param(self.name, "urgency_s", urgency_s, 0.01, 100.0)
        _check_param(self.name, "people_weight", people_weight, 0.0, 1e4)
        speeds = list(speeds_mps) if isinstance(speeds_mps, (list, tuple)) else [speeds_mps]
        for v in speeds:
            _check_param(self.name, "speeds_mps", v, 0.0, float(env.cfg.robot.max_speed_mps))
        speeds = [float(v) for v in speeds]
        self.margin, self.urgency, self.w_people = float(margin_m), float(urgency_s), float(people_weight)
        self.a_max = float(env.cfg.robot.max_accel_mps2)
        self.box_pose = wp.to_torch(env.world.box_pose)
        self.box_half = wp.to_torch(env.world.box_half)
        dev = env.device
        headings = int(headings)
        ang = torch.arange(headings, device=dev, dtype=torch.float32) * (2.0 * math.pi / headings)
        spd = torch.tensor(speeds, device=dev, dtype=torch.float32)
        # candidate velocities in the frame of the pursuit direction: (K, 2), K = 1 + speeds x headings
        cand = torch.stack([spd[:, None] * torch.cos(ang), spd[:, None] * torch.sin(ang)], -1).reshape(-1, 2)
        self.cand_local = torch.cat([torch.zeros(1, 2, device=dev), cand], 0)
        self.t = torch.arange(1, DWA_STEPS + 1, device=dev, dtype=torch.float32) * (float(horizon_s) / DWA_STEPS)

    def ignores_robot(self) -> torch.Tensor:
        """(N, P) bool: which crowd slots the reset drew as ignoring the robot (the oracle's knowledge)."""
        return self.env.ignores_robot()

    def rollout(self, xy, v, vc):
        """Robot positions (N, K, T, 2) when the velocity ``v`` (N, 2) moves to each candidate ``vc`` (N, K, 2)
        at the acceleration limit and then holds it."""
        dv = vc - v[:, None, :]
        dvn = torch.linalg.norm(dv, dim=-1, keepdim=True).clamp(min=1e-6)         # (N, K, 1)
        t_acc = dvn / self.a_max                                                   # time to reach it
        t = self.t[None, None, :, None]                                            # (1, 1, T, 1)
        ta = torch.minimum(t, t_acc[:, :, None])                                   # (N, K, T, 1)
        # displacement: v t + (dv / |dv|) (a ta^2 / 2 + a ta (t - ta))
        u = (dv / dvn)[:, :, None, :]
        disp = v[:, None, None, :] * t + u * self.a_max * (0.5 * ta * ta + ta * (t - ta))
        return xy[:, None, None, :] + disp

    def __call__(self, obs: TensorDict | None = None) -> torch.Tensor:
        pose, vel, heading, _ = self.target()
        xy, v = pose[:, :2], vel[:, :2]
        c, s = torch.cos(heading), torch.sin(heading)
        cl = self.cand_local
        vc = torch.stack([c[:, None] * cl[:, 0] - s[:, None] * cl[:, 1],
                          s[:, None] * cl[:, 0] + c[:, None] * cl[:, 1]], -1)      # (N, K, 2) world frame
        traj = self.rollout(xy, v, vc)                                             # (N, K, T, 2)
        e = torch.stack([c, s], -1)
        progress = ((traj[:, :, -1, :] - xy[:, None, :]) * e[:, None, :]).sum(-1)   # (N, K) [m]
        # people at constant velocity
        pxy, pv, active = self.env.pedestrian_state()
        ppos = pxy[:, None, :, :] + pv[:, None, :, :] * self.t[None, :, None, None]  # (N, T, P, 2)
        gap = torch.linalg.norm(traj[:, :, :, None, :] - ppos[:, None], dim=-1) \
            - self.robot_radius - PED_FOOTPRINT_RADIUS_M                            # (N, K, T, P)
        gap = torch.where(active[:, None, None, :], gap, torch.full_like(gap, 1e3))
        urgency = 1.0 / (1.0 + self.t / self.urgency)                             # sooner costs more
        margin = torch.full_like(active, self.margin, dtype=gap.dtype)           # (N, P) clearance per person
        if self.inattentive_margin is not None:
            margin = torch.where(self.ignores_robot(), self.inattentive_margin, margin)
        margin = margin[:, None, None, :]
        near = (margin - gap).clamp(min=0.0) / margin                               # 0 .. 1 (touching)
        people_cost = (near.amax(dim=3) * urgency).amax(dim=2)                      # (N, K)
        # boxes (walls, obstacles): the rim inside a box or closer than the wall margin
        N, K, T, _ = traj.shape
        sd, _ = box_signed_distance(traj.reshape(N, K * T, 2), self.box_pose, self.box_half)
        sd = torch.where(self.box_half[:, None, :, 0] > 0, sd, torch.full_like(sd, 1e3)).amin(-1)
        wall_cost = ((DWA_WALL_MARGIN_M - (sd - self.robot_radius)).clamp(min=0.0) / DWA_WALL_MARGIN_M)
        wall_cost = wall_cost.reshape(N, K, T).amax(-1)
        score = progress - self.w_people * people_cost - DWA_WALL_WEIGHT * wall_cost
        best = score.argmax(dim=1)
        vbest = vc[torch.arange(N, device=vc.device), best]
        speed = torch.linalg.norm(vbest, dim=-1)
        theta = torch.where(speed > 1e-4, torch.atan2(vbest[:, 1], vbest[:, 0]), heading)
        return velocity_to_actions(speed, theta, pose[:, 2], self.v_max)


def _check_param(baseline: str, name: str, value, lo: float, hi: float):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (lo <= value <= hi):
        raise ValueError(f"baseline {baseline}: {name}={value!r} outside the allowed range [{lo}, {hi}]")


def baseline_params(name: str) -> dict:
    """The tunable parameters of baseline ``name`` and their defaults (its constructor's keyword arguments)."""
    import inspect

    out = {}
    for cls in _TABLE[name].__mro__:
        if cls is object:
            continue
        for p in list(inspect.signature(cls.__init__).parameters.values())[2:]:
            if p.kind is p.KEYWORD_ONLY or p.kind is p.POSITIONAL_OR_KEYWORD:
                out.setdefault(p.name, p.default)
    return out


def make_baseline(name: str, env, **params) -> Callable[[TensorDict], torch.Tensor]:
    """The baseline controller ``name`` (one of :data:`BASELINES`) for ``env``; ``policy(obs) -> (N, 3)``.
    ``params`` override its defaults (:func:`baseline_params` lists them; e.g. ``cruise_speed_mps=0.6``)."""
    if name not in _TABLE:
        raise ValueError(f"unknown baseline {name!r}; allowed {list(BASELINES)}")
    allowed = baseline_params(name)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(f"baseline {name} has no parameter {unknown[0]!r}; allowed {sorted(allowed)}")
    return _TABLE[name](env, **params)


_TABLE = {cls.name: cls for cls in (FollowBaseline, FreezeBaseline, SocialForceBaseline, DWABaseline)}
BASELINES: tuple[str, ...] = tuple(_TABLE)
