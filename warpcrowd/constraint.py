"""A Lagrange multiplier on the episode violation rate (config ``ConstraintConfig``, off by default).

The paper's objective trades contact against progress through fixed reward scales; with them, every longer
run in train/RESULTS.md got faster, not safer. Constrained RL states the safety goal directly:

    maximise E[return]  subject to  P(episode ends in a violation) <= d

and solves the Lagrangian max_pi min_{lambda >= 0} E[return] - lambda (P(violation) - d) by alternating PPO
steps on the policy with a projected gradient step on lambda after every rollout (PPO-Lagrangian; Ray,
Achiam & Amodei 2019, "Benchmarking Safe Exploration"; one critic for reward and cost together, which is
exact while lambda moves slowly against the critic's updates). The cost of an episode is its violation
indicator, which the task already pays once on the violating step, so the multiplier only adds ``-lambda``
to that step's reward.

Hand-written instead of a library: rsl-rl 5.5.1 has no cost critic or multiplier, and the update is two
lines. lambda stays on the device (no host sync in the control step).
"""

from __future__ import annotations

import torch


class ViolationMultiplier:
    """lambda >= 0 [reward units], stepped once per rollout from that rollout's finished episodes."""

    def __init__(self, cfg, device):
        self.cfg = cfg
        self.enabled = cfg.enabled
        self.value = torch.zeros((), device=device)

    def penalty(self, violation: torch.Tensor) -> torch.Tensor:
        """(N,) the extra reward of this step: -lambda where a violation ended the episode, else 0."""
        return -self.value * violation.float()

    def scale(self, reward: torch.Tensor) -> torch.Tensor:
        """The step's total reward, divided by 1 + lambda where ``constraint.normalize_reward`` is set (the PID
        Lagrangian's normalisation, Stooke et al. 2020: max (R - lambda C) / (1 + lambda) has the same optimum
        for a fixed lambda and keeps the critic's targets on one scale while lambda moves)."""
        return reward / (1.0 + self.value) if self.cfg.normalize_reward else reward

    def update(self, violations: torch.Tensor, episodes: torch.Tensor) -> None:
        """Dual step from one rollout: ``violations`` of ``episodes`` finished episodes (0-d tensors). A rollout
        in which no episode finished leaves lambda unchanged."""
        if not self.enabled:
            return
        rate = violations / episodes.clamp(min=1.0)
        step = self.cfg.multiplier_lr * (rate - self.cfg.violation_rate)
        new = (self.value + step).clamp(0.0, self.cfg.multiplier_max)
        self.value = torch.where(episodes > 0, new, self.value)

    def state(self) -> float:
        return float(self.value)

    def load_state(self, value: float) -> None:
        if not (0.0 <= value <= self.cfg.multiplier_max):
            raise ValueError(f"constraint multiplier {value!r} is out of range; allowed "
                             f"[0.0, {self.cfg.multiplier_max}] (constraint.multiplier_max)")
        self.value = torch.full((), float(value), device=self.value.device)
