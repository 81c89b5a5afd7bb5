"""The mirror image of a controller: the same weights for a crowd that keeps to the other side.

Reflecting the world in the robot's own x-z plane (y -> -y in the robot frame) maps right-hand traffic onto
left-hand traffic. Everything the robot senses and commands has a mirror image that is again a valid
observation or action, so for any policy ``pi`` the mirrored policy

    pi_m(o) = M_a(pi(M_o(o)))

acts in the mirrored world exactly as ``pi`` acts in the original (``tests/test_mirror.py`` checks it on a
rollout: a world and its mirror image, ``pi`` in one and ``pi_m`` in the other, give mirrored trajectories). A
robot whose weights learned a right-hand crowd, deployed where people keep left, can run ``pi_m``
(``train/eval.py --mirror``), or ship it as such (``train/export.py --mirror``: ``MirroredActor``). In training, ``augment`` is rsl-rl's symmetry augmentation function
(``train.mirror_augmentation``, ``train.mirror_loss_coef``).

The maps follow the observation groups of ``warpcrowd.task`` (its module docstring has the layout):
  depth       every camera image flipped left-right (the cameras sit on the robot's x axis, principal point
              at the image centre: column j and W-1-j look at mirrored bearings)
  state       lateral velocity, yaw rate, the two angle actions and the goal direction's sine change sign
  waypoints   every y changes sign
  contact     the force direction's y changes sign
  privileged  every nearest person's y and lateral velocity change sign (empty slots, at FAR_PERSON_M, stay)
  attention   stays (who ignores the robot does not change in a mirror)
  aux_targets wall left and wall right swap places
  actions     a0 (speed) stays; a1 (motion direction, a fraction of pi from the heading) and a2 (camera
              heading offset) change sign (a1 = +1 and -1 are both straight back)
"""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDict
from torch import nn

from warpcrowd.task import FAR_PERSON_M

ACTION_SIGNS = (1.0, -1.0, -1.0)
# robot-frame velocity (x, y), yaw rate, previous actions (3), goal distance, goal direction (cos, sin)
STATE_SIGNS = (1.0, -1.0, -1.0, *ACTION_SIGNS, 1.0, 1.0, -1.0)
# peak force ratio, its direction (x, y), people in contact, impulse, wall force ratio
CONTACT_SIGNS = (1.0, 1.0, -1.0, 1.0, 1.0, 1.0)
PERSON_SIGNS = (1.0, -1.0, 1.0, -1.0)          # a nearest person in "privileged": x, y, vx, vy
AUX_ORDER = (1, 0, 2)                          # (wall left, wall right, nearest human) -> right, left, human


def group_signs(group: str, width: int) -> tuple[float, ...]:
    """The mirror's sign per entry of a 1-D observation group that a sign flip mirrors (state, waypoints,
    contact); ValueError for any other group, or a width that does not match the group's layout."""
    if group == "waypoints":
        if width % 2:
            raise ValueError(f"cannot mirror waypoints of odd width {width}")
        return (1.0, -1.0) * (width // 2)
    signs = {"state": STATE_SIGNS, "contact": CONTACT_SIGNS}.get(group)
    if signs is None:
        raise ValueError(f"observation group {group!r} has no sign-flip mirror image (warpcrowd.mirror)")
    if width != len(signs):
        raise ValueError(f"cannot mirror a {group!r} group of width {width}; expected {len(signs)}")
    return signs


def _signed(x: torch.Tensor, signs) -> torch.Tensor:
    if x.shape[-1] != len(signs):
        raise ValueError(f"cannot mirror a group of width {x.shape[-1]}; expected {len(signs)}")
    return x * torch.tensor(signs, dtype=x.dtype, device=x.device)


def mirror_actions(actions: torch.Tensor) -> torch.Tensor:
    """(N, 3) actions of the mirrored world (a new tensor)."""
    return _signed(actions, ACTION_SIGNS)


def mirror_observations(obs: TensorDict) -> TensorDict:
    """The observation the robot would get in the mirror image of its world (new tensors; groups it does not
    know are refused rather than passed through unmirrored)."""
    out = {}
    for key, x in obs.items():
        if key == "depth":
            out[key] = torch.flip(x, dims=(-1,))
        elif key in ("state", "waypoints", "contact"):
            out[key] = _signed(x, group_signs(key, x.shape[-1]))
        elif key == "privileged":
            people, tail = x[..., :-2].reshape(*x.shape[:-1], -1, 4), x[..., -2:]
            empty = (people[..., :2] == FAR_PERSON_M).all(-1, keepdim=True)      # no one there: stays put
            people = torch.where(empty, people, _signed(people, PERSON_SIGNS))
            out[key] = torch.cat([people.reshape(*x.shape[:-1], -1), tail], -1)
        elif key == "aux_targets":
            out[key] = x[..., list(AUX_ORDER)].clone()
        elif key == "attention":                      # who ignores the robot: the same people in the mirror
            out[key] = x.clone()
        else:
            raise ValueError(f"observation group {key!r} has no mirror image defined (warpcrowd.mirror)")
    return TensorDict(out, batch_size=obs.batch_size, device=obs.device)


def mirrored(policy: Callable[[TensorDict], torch.Tensor]) -> Callable[[TensorDict], torch.Tensor]:
    """``obs -> actions`` of ``policy`` seen in a mirror: for a crowd that keeps to the other side."""
    def policy_m(obs: TensorDict) -> torch.Tensor:
        return mirror_actions(policy(mirror_observations(obs)))
    return policy_m


def augment(env=None, obs: TensorDict | None = None, actions: torch.Tensor | None = None):
    """rsl-rl's ``Symmetry.data_augmentation_func``: ``[originals; mirror images]`` of a mini-batch's observations
    and actions (either may be None). Mirrored transitions keep their original's returns and advantages: right
    for a crowd that keeps either side evenly (``crowd.traffic_side="random"``); in a right-hand crowd they
    stand for the left-hand one the robot never meets."""
    out_obs = None if obs is None else torch.cat([obs, mirror_observations(obs)], dim=0)
    out_act = None if actions is None else torch.cat([actions, mirror_actions(actions)], dim=0)
    return out_obs, out_act


# ------------------------------------------------------------------------------------------- export


class MirroredActor(nn.Module):
    """An actor's mirror image in the shape ``warpcrowd.policy.export_policy`` exports: rsl-rl's TorchScript and
    ONNX modules of ``actor`` behind the mirror maps (the concatenated 1-D input times its signs, every image
    flipped left-right, the actions times theirs), so a deployment gets ``pi_m`` as one file. The 1-D groups'
    widths come from an observation TensorDict ``obs``; an actor that reads the privileged group (whose empty
    slots are not a sign flip) is refused."""

    mirrored = True

    def __init__(self, actor: nn.Module, obs: TensorDict):
        super().__init__()
        self.actor = actor
        signs = []
        for g in actor.obs_groups:
            signs.extend(group_signs(g, obs[g].shape[-1]))
        if len(signs) != actor.obs_dim:
            raise ValueError(f"the 1-D groups {actor.obs_groups} have {len(signs)} values; the actor reads {actor.obs_dim}")
        self.register_buffer("signs_1d", torch.tensor(signs, dtype=torch.float32))
        self.register_buffer("action_signs", torch.tensor(ACTION_SIGNS, dtype=torch.float32))
        for name in ("obs_groups", "obs_dim", "obs_groups_2d", "obs_channels_2d", "obs_dims_2d"):
            setattr(self, name, getattr(actor, name))       # what warpcrowd.policy.actor_io reads
        self.ensemble_size = getattr(actor, "ensemble_size", 1)   # the mirror of an ensemble says so too

    def as_jit(self) -> nn.Module:
        return _MirroredJit(self.actor.as_jit(), self.signs_1d.cpu(), self.action_signs.cpu())

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        return _MirroredOnnx(self.actor.as_onnx(verbose=verbose), self.signs_1d.cpu(), self.action_signs.cpu())


class _MirroredExport(nn.Module):
    """rsl-rl's export module ``inner`` and the mirror's signs; the subclasses take its two call conventions."""

    def __init__(self, inner: nn.Module, signs_1d: torch.Tensor, action_signs: torch.Tensor):
        super().__init__()
        self.inner = inner
        self.register_buffer("signs_1d", signs_1d)
        self.register_buffer("action_signs", action_signs)


class _MirroredJit(_MirroredExport):
    def forward(self, obs_1d: torch.Tensor, obs_2d: list[torch.Tensor]) -> torch.Tensor:
        flipped = [torch.flip(x, dims=[-1]) for x in obs_2d]
        return self.inner(obs_1d * self.signs_1d, flipped) * self.action_signs

    @torch.jit.export
    def reset(self) -> None:
        pass


class _MirroredOnnx(_MirroredExport):
    def forward(self, obs_1d: torch.Tensor, *obs_2d: torch.Tensor) -> torch.Tensor:
        flipped = [torch.flip(x, dims=[-1]) for x in obs_2d]
        return self.inner(obs_1d * self.signs_1d, *flipped) * self.action_signs

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        return self.inner.get_dummy_inputs()

    @property
    def input_names(self) -> list[str]:
        return self.inner.input_names

    @property
    def output_names(self) -> list[str]:
        return self.inner.output_names
