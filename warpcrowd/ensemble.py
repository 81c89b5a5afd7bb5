"""A policy ensemble: the mean action of several trained policies.

Policies trained by the same command at different training seeds fail partly different trials (train/RESULTS.md,
"How much of a trial's outcome is the trial"); the mean of their deterministic actions,

    pi_e(o) = (1/K) sum_k pi_k(o),

is the classic way to spend that disagreement (an ensemble of the members' action means; every member sees the
same observation, whose previous-action entries are the ensemble's own). ``train/eval.py --checkpoint A B C``
evaluates it and ``train/export.py --checkpoint A B C`` ships it as one TorchScript / ONNX file
(:class:`EnsembleActor`). Members must read the same observation groups and have been trained on the same robot
and physics (``train/eval.py`` checks the stored configs), else the mean of their actions means nothing.

The mean, not a vote or a median: the three actions are continuous (speed, motion direction, camera offset), and
for members that keep to the same side of their path the mean stays on that side. Members that disagree on a
side (one passes a person left, one right) average to a compromise; the evaluation measures whether that costs.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from tensordict import TensorDict
from torch import nn

Policy = Callable[[TensorDict], torch.Tensor]


def averaged(policies: Sequence[Policy]) -> Policy:
    """``obs -> actions``: the mean of ``policies``' actions on the same observation (one policy: itself)."""
    members = list(policies)
    if not members:
        raise ValueError("an ensemble needs at least one policy")
    if len(members) == 1:
        return members[0]

    def policy_e(obs: TensorDict) -> torch.Tensor:
        return torch.stack([p(obs) for p in members]).mean(0)

    return policy_e


# ------------------------------------------------------------------------------------------- export

_IO_NAMES = ("obs_groups", "obs_dim", "obs_groups_2d", "obs_channels_2d", "obs_dims_2d")


class EnsembleActor(nn.Module):
    """Actors in the shape ``warpcrowd.policy.export_policy`` exports: rsl-rl's TorchScript and ONNX modules of
    every member behind one mean, so a deployment gets ``pi_e`` as one file. Members whose input layouts differ
    (groups, widths, image shapes) are refused, naming the first difference."""

    ensemble_size: int

    def __init__(self, actors: Sequence[nn.Module]):
        super().__init__()
        actors = list(actors)
        if len(actors) < 2:
            raise ValueError(f"an ensemble export needs at least 2 actors; got {len(actors)}")
        for i, a in enumerate(actors[1:], start=1):
            for name in _IO_NAMES:
                if getattr(a, name) != getattr(actors[0], name):
                    raise ValueError(f"ensemble member {i} reads {name}={getattr(a, name)!r}; member 0 reads "
                                     f"{getattr(actors[0], name)!r}")
        self.actors = nn.ModuleList(actors)
        self.ensemble_size = len(actors)
        for name in _IO_NAMES:
            setattr(self, name, getattr(actors[0], name))       # what warpcrowd.policy.actor_io reads

    def as_jit(self) -> nn.Module:
        return _EnsembleJit([a.as_jit() for a in self.actors])

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        return _EnsembleOnnx([a.as_onnx(verbose=verbose) for a in self.actors])


class _EnsembleJit(nn.Module):
    def __init__(self, inner: list[nn.Module]):
        super().__init__()
        self.inner = nn.ModuleList(inner)

    def forward(self, obs_1d: torch.Tensor, obs_2d: list[torch.Tensor]) -> torch.Tensor:
        outs: list[torch.Tensor] = []
        for m in self.inner:                 # a loop, not a comprehension: TorchScript unrolls it over the list
            outs.append(m(obs_1d, obs_2d))
        return torch.stack(outs).mean(0)

    @torch.jit.export
    def reset(self) -> None:
        pass


class _EnsembleOnnx(nn.Module):
    def __init__(self, inner: list[nn.Module]):
        super().__init__()
        self.inner = nn.ModuleList(inner)

    def forward(self, obs_1d: torch.Tensor, *obs_2d: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(obs_1d, *obs_2d) for m in self.inner]).mean(0)

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        return self.inner[0].get_dummy_inputs()

    @property
    def input_names(self) -> list[str]:
        return self.inner[0].input_names

    @property
    def output_names(self) -> list[str]:
        return self.inner[0].output_names
