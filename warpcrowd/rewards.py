"""Reward terms, one small named function each (legged_gym style); scales live in ``RewardConfig``.

The paper's minimal task: 1) follow the coarse global path, 2) minimise disturbance = contact force /
130 N (ISO/TS 15066 lower-leg pain threshold), so the policy can reason about tolerable contact. On top:
a violation penalty (the episode ends), a goal bonus, a per-step time cost, an action-rate
(smoothness) cost and, off by default, an approach cost (the robot's own speed into a person it is about
to touch, beyond a safe speed), a collision-course cost (the closing speed of anyone, walker or robot, who at
the present velocities would touch the robot within a second) and a blind-motion cost (its speed in a direction
no camera sees); a term whose scale is 0 is switched off and not computed.
Rewards are per control step (0.1 s); the total is the sum of scale * term.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from warpcrowd.config import TaskConfig
from warpcrowd.sensors import heading_in_view

# The approach term: people whose footprint is within APPROACH_GAP_M of the robot's rim count as about to be
# touched; driving into them faster than APPROACH_SAFE_SPEED_MPS costs. 0.3 m/s into a standing person peaks
# near 74 N, about half the 130 N threshold (docs/contact_model.md: 0 / 74 / 148 N at 0 / 0.3 / 0.6 m/s).
APPROACH_GAP_M = 0.3
APPROACH_SAFE_SPEED_MPS = 0.3
# The collision-course term: a person counts as on a collision course if, both keeping their present velocities,
# the robot's rim and the person's footprint would touch within COLLISION_HORIZON_S (1 s: a walker at 1.34 m/s is
# then 1.3 m away, and the robot at its 1.2 m/s top speed can still move most of a body width aside); closing
# faster than APPROACH_SAFE_SPEED_MPS costs, whoever of the two moves.
COLLISION_HORIZON_S = 1.0
# The blind-motion term: speed beyond BLIND_SAFE_SPEED_MPS in a direction outside every camera's horizontal field
# of view costs. The evaluation's blind_motion_rate counts a step as moving above the same speed
# (evaluation.BLIND_MOTION_MIN_SPEED_MPS is this constant), so the cost aims at what that rate measures.
BLIND_SAFE_SPEED_MPS = 0.2


@dataclass
class StepContext:
    progress_delta_m: torch.Tensor   # (N,) arc length gained along the path this step [m]
    path_distance_m: torch.Tensor    # (N,) distance to the nearest path point [m]
    force_ratio: torch.Tensor        # (N,) peak contact force this step / 130 N
    violation: torch.Tensor          # (N,) bool, 130 N exceeded
    reached: torch.Tensor            # (N,) bool, goal reached
    actions: torch.Tensor            # (N, 3) clamped actions this step
    prev_actions: torch.Tensor       # (N, 3)
    behind_furthest_m: torch.Tensor  # (N,) how far the robot was behind the furthest path point it had reached,
                                     # at the start of this step [m] (>= 0)
    closing_speed_mps: torch.Tensor | None = None  # (N,) robot's fastest approach to anyone within
                                                   # APPROACH_GAP_M [m/s] (closing_speed); only when needed
    collision_course_mps: torch.Tensor | None = None  # (N,) fastest closing speed of anyone on a collision course
                                                      # with the robot [m/s] (collision_course_speed); only when needed
    blind_speed_mps: torch.Tensor | None = None    # (N,) robot speed if it moves where no camera looks, else 0
                                                   # [m/s] (blind_speed); only when needed
    path_tolerance_m: float = TaskConfig.path_tolerance_m  # distances from the path up to this are free [m]


def progress(c: StepContext):
    """Metres gained along the A* path (negative when going back)."""
    return c.progress_delta_m


def behind_furthest(c: StepContext):
    """Metres behind the furthest path point reached, at the start of the step: a charge for every step spent
    having given ground. With ``behind_furthest = -progress`` the two terms sum to ``progress * (s_t - max_{t'<t}
    s_t')``, the progress reward every policy trained before 2026-12-24 (db712c9) learned with, the three shipped ones
    included (up to its clamp at +-1 m a step). On by default at -2.0 against progress 2.0: of three runs of the
    look_tied recipe trained without it, two lost 6-9 points below 1.0 p/m^2 and one was level (train/RESULTS.md,
    "The progress reward fixed", "The A/B at one code state")."""
    return c.behind_furthest_m


def path_deviation(c: StepContext):
    """Distance from the path beyond ``task.path_tolerance_m`` (0.5 m) [m] (crowds force detours; small ones are
    free)."""
    return (c.path_distance_m - c.path_tolerance_m).clamp(min=0.0)


def disturbance(c: StepContext):
    """The paper's disturbance: contact force as a ratio of the 130 N pain threshold."""
    return c.force_ratio


def violation(c: StepContext):
    return c.violation.float()


def goal(c: StepContext):
    return c.reached.float()


def time(c: StepContext):
    return torch.ones_like(c.force_ratio)


def action_rate(c: StepContext):
    return ((c.actions - c.prev_actions) ** 2).sum(-1)


def approach(c: StepContext):
    """The robot's own speed into a person within reach, beyond the safe speed [m/s] (people walking into a
    standing robot cost nothing: the robot is not to blame, and it cannot learn from it here)."""
    return (c.closing_speed_mps - APPROACH_SAFE_SPEED_MPS).clamp(min=0.0)


def collision_course(c: StepContext):
    """The closing speed of the fastest person on a collision course with the robot, beyond the safe speed [m/s].
    Unlike ``approach`` it charges people walking into the robot too: the robot can step out of their way (the
    violation alone does not teach that: a policy that fears contact brakes, and the walkers who ignore it walk
    into it; train/RESULTS.md, "Reward scales from scratch")."""
    return (c.collision_course_mps - APPROACH_SAFE_SPEED_MPS).clamp(min=0.0)


def blind_motion(c: StepContext):
    """The robot's speed in a direction no camera sees, beyond BLIND_SAFE_SPEED_MPS [m/s]: the shipped policy's
    robot-initiated violations sit 25-75 deg right of its camera's axis (train/RESULTS.md, "Where on the robot the
    violations come from"); this asks it to turn its camera to where it drives (it has the yaw action for that)."""
    return (c.blind_speed_mps - BLIND_SAFE_SPEED_MPS).clamp(min=0.0)


TERMS = {"progress": progress, "behind_furthest": behind_furthest, "path_deviation": path_deviation,
         "disturbance": disturbance, "violation": violation, "goal": goal, "time": time, "action_rate": action_rate,
         "approach": approach, "collision_course": collision_course, "blind_motion": blind_motion}


def active_terms(reward_cfg) -> list[str]:
    return [f.name for f in dataclasses.fields(reward_cfg) if getattr(reward_cfg, f.name) != 0.0]


def closing_speed(robot_xy, robot_vel_xy, ped_xy, ped_active, contact_dist_m: float):
    """(N,) the robot's fastest approach to anyone within reach: max over people whose centre is closer than
    ``contact_dist_m + APPROACH_GAP_M`` (robot radius + person footprint = touching) of the robot velocity's
    component toward them, clamped at 0; 0 if nobody is within reach.

    robot_xy, robot_vel_xy (N, 2) [m, m/s]; ped_xy (N, P, 2) [m]; ped_active (N, P) bool."""
    rel = ped_xy - robot_xy[:, None, :]
    dist = torch.linalg.norm(rel, dim=-1)
    near = ped_active & (dist < contact_dist_m + APPROACH_GAP_M)
    toward = (rel * robot_vel_xy[:, None, :]).sum(-1) / dist.clamp(min=1e-6)
    return torch.where(near, toward, torch.zeros_like(toward)).amax(dim=1).clamp(min=0.0)


def collision_course_speed(robot_xy, robot_vel_xy, ped_xy, ped_vel_xy, ped_active, contact_dist_m: float,
                           horizon_s: float = COLLISION_HORIZON_S):
    """(N,) the fastest closing speed among people on a collision course with the robot, 0 if none.

    Both are taken to keep their present velocities (the relative motion is a straight line, the closed form of the
    closest approach: t* = -(r . v) / |v|^2 with r and v the person's position and velocity relative to the robot).
    A person is on a collision course when the distance between the centres falls below ``contact_dist_m`` (robot
    radius + person footprint) at some time in [0, horizon_s], i.e. at t* clamped to that interval, and the two are
    closing; the closing speed is -(r . v) / |r| [m/s], whoever of the two moves.

    robot_xy, robot_vel_xy (N, 2) [m, m/s]; ped_xy, ped_vel_xy (N, P, 2) [m, m/s]; ped_active (N, P) bool."""
    rel = ped_xy - robot_xy[:, None, :]
    vrel = ped_vel_xy - robot_vel_xy[:, None, :]
    r_dot_v = (rel * vrel).sum(-1)
    closing = -r_dot_v / torch.linalg.norm(rel, dim=-1).clamp(min=1e-6)
    t_star = (-r_dot_v / (vrel * vrel).sum(-1).clamp(min=1e-12)).clamp(0.0, horizon_s)
    d_min = torch.linalg.norm(rel + vrel * t_star[..., None], dim=-1)
    on_course = ped_active & (closing > 0.0) & (d_min < contact_dist_m)
    return torch.where(on_course, closing, torch.zeros_like(closing)).amax(dim=1).clamp(min=0.0)


def blind_speed(robot_vel_xy, robot_yaw, camera_yaws_rad, half_hfov_rad: float):
    """(N,) the robot's planar speed [m/s] where its direction of motion lies outside every camera's horizontal
    field of view (sensors.heading_in_view, as the shield and the evaluation judge it), else 0.

    robot_vel_xy (N, 2) world frame [m/s]; robot_yaw (N,) [rad]; camera_yaws_rad (C,) mount yaws in the robot frame."""
    heading = torch.atan2(robot_vel_xy[:, 1], robot_vel_xy[:, 0]) - robot_yaw
    speed = torch.linalg.norm(robot_vel_xy, dim=-1)
    return torch.where(heading_in_view(heading, camera_yaws_rad, half_hfov_rad), torch.zeros_like(speed), speed)


def compute(reward_cfg, ctx: StepContext):
    """Total reward (N,) and each scaled term (for logging)."""
    terms = {name: getattr(reward_cfg, name) * TERMS[name](ctx) for name in active_terms(reward_cfg)}
    total = torch.stack(list(terms.values()), 0).sum(0) if terms else torch.zeros_like(ctx.force_ratio)
    return total, terms
