"""Reward terms, one small named function each (legged_gym style); scales live in ``RewardConfig``.

The paper's minimal task: 1) follow the coarse global path, 2) minimise disturbance = contact force /
130 N (ISO/TS 15066 lower-leg pain threshold), so the policy can reason about tolerable contact. On top:
a violation penalty (the episode ends), a goal bonus, a per-step time cost and an action-rate
(smoothness) cost; a term whose scale is 0 is switched off and not computed.
Rewards are per control step (0.1 s); the total is the sum of scale * term.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch


@dataclass
class StepContext:
    progress_delta_m: torch.Tensor   # (N,) arc length gained along the path this step [m]
    path_distance_m: torch.Tensor    # (N,) distance to the nearest path point [m]
    force_ratio: torch.Tensor        # (N,) peak contact force this step / 130 N
    violation: torch.Tensor          # (N,) bool, 130 N exceeded
    reached: torch.Tensor            # (N,) bool, goal reached
    actions: torch.Tensor            # (N, 3) clamped actions this step
    prev_actions: torch.Tensor       # (N, 3)


def progress(c: StepContext):
    """Metres gained along the A* path (negative when going back)."""
    return c.progress_delta_m


def path_deviation(c: StepContext):
    """Distance from the path beyond a 0.5 m corridor [m] (crowds force detours; small ones are free)."""
    return (c.path_distance_m - 0.5).clamp(min=0.0)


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


TERMS = {"progress": progress, "path_deviation": path_deviation, "disturbance": disturbance,
         "violation": violation, "goal": goal, "time": time, "action_rate": action_rate}


def active_terms(reward_cfg) -> list[str]:
    return [f.name for f in dataclasses.fields(reward_cfg) if getattr(reward_cfg, f.name) != 0.0]


def compute(reward_cfg, ctx: StepContext):
    """Total reward (N,) and each scaled term (for logging)."""
    terms = {name: getattr(reward_cfg, name) * TERMS[name](ctx) for name in active_terms(reward_cfg)}
    total = torch.stack(list(terms.values()), 0).sum(0) if terms else torch.zeros_like(ctx.force_ratio)
    return total, terms
