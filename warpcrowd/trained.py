"""What a trained policy was trained on, and the config a run of it starts from (train/eval.py, play.py, export.py).

A checkpoint (or an exported policy.pt) stores the warpcrowd config of its training run. The robot and physics in
it are what its actions mean something in: with ``robot.heading_follows_motion`` the third action is ignored, so
the camera-tied policies must be run on a robot with the tie. Every command that runs a checkpoint starts from
:func:`protocol_base` of :func:`checkpoint_cfg` (the protocol's flags and ``--set`` go on top) and says where the
result differs from training (:func:`training_differences`); an ensemble's members must agree (:func:`ensemble_cfg`).
:func:`run_config` is that whole way, for train/eval.py and train/play.py.
"""

from __future__ import annotations

import copy
import sys

from warpcrowd.config import ConfigError, CrowdConfig, RandomizationConfig, WarpCrowdConfig


def checkpoint_cfg(path: str) -> WarpCrowdConfig | None:
    """The warpcrowd config stored in a checkpoint, or in an exported policy's ``warpcrowd_io.json`` (None for
    an old checkpoint or an export that recorded none)."""
    from warpcrowd.checkpoint import load_checkpoint, stored_warpcrowd_cfg
    from warpcrowd.evaluation import _is_torchscript, exported_io

    if _is_torchscript(path):
        d = exported_io(path).get("warpcrowd_cfg")
    else:
        d = stored_warpcrowd_cfg(load_checkpoint(path, map_location="cpu", required_keys=("actor_state_dict",)))
    if not isinstance(d, dict):
        return None
    try:
        cfg = WarpCrowdConfig.from_dict(d)
    except (ConfigError, TypeError) as e:
        print(f"[warpcrowd] warning: the checkpoint's config is not usable ({e}); using defaults", file=sys.stderr)
        return None
    cfg.scene.stage_paths = []          # the hallways of an evaluation or a play come from its flags
    cfg.scene.stage_dir = None
    return cfg


def rollout_cfg(path: str, num_envs: int, device: str | None, seed: int) -> WarpCrowdConfig:
    """A checkpoint's own training config (its crowd, hallways, robot and rewards) resized to ``num_envs`` worlds on
    ``device`` with ``seed``: for measuring a policy on its own states (benchmarks/critic_explained_variance.py,
    benchmarks/imitation_gap.py), not for the protocol (:func:`protocol_base`). A ConfigError if it stores none."""
    cfg = checkpoint_cfg(path)
    if cfg is None:
        raise ConfigError(f"--checkpoint {path!r} stores no warpcrowd config to roll it out in")
    cfg.num_envs, cfg.device, cfg.seed = num_envs, device, seed
    return cfg


def protocol_base(trained: WarpCrowdConfig | None) -> WarpCrowdConfig | None:
    """The starting config of an evaluation (or a played trial) from a checkpoint's: the same robot and physics,
    but no domain randomisation (a training aid; the protocol's robot is the nominal one) and the protocol's crowd,
    not the one trained in (a policy trained among more inattentive walkers, or in mixed traffic, is tested in the
    crowd every other method is). ``--set randomization.*`` and ``--set crowd.*`` change them again, e.g. to
    measure robustness to a slippery floor or left-hand traffic. The imitation loss's planner labels
    (``train.imitation_coef``) are a training aid too: an evaluation does not compute them."""
    if trained is None:
        return None
    cfg = copy.deepcopy(trained)
    cfg.randomization = RandomizationConfig()
    cfg.crowd = CrowdConfig()
    cfg.train.imitation_coef = 0.0
    return cfg


# The config sections that make up the dynamics a policy acts in. The protocol evaluates every policy in the
# evaluation's own physics (the flags' defaults unless given) and without domain randomisation, so a checkpoint
# trained otherwise is evaluated in physics it has not seen: said, not silent. The separation shield counts too: it
# scales the command between the policy and the drive, so a policy trained behind it acts in other dynamics without it.
DYNAMICS_SECTIONS = ("physics", "robot", "pedestrian", "contact", "randomization", "shield")
# The crowd is the test's, not the policy's (protocol_base), so a run in another crowd than the training one is said
# too; its density is the protocol's own business (the evaluation's levels), never a difference.
CROWD_SECTIONS = ("crowd",)
PROTOCOL_KEYS = {("crowd", "density_ppm2"), ("crowd", "density_range_ppm2")}


def training_differences(trained: WarpCrowdConfig | None, evaluated: WarpCrowdConfig,
                         sections: tuple[str, ...] = DYNAMICS_SECTIONS) -> list[str]:
    """``"section.key trained -> evaluated"`` for every setting of ``sections`` (default: the dynamics) in which
    the evaluation differs from the checkpoint's training config (empty when there is none to compare with)."""
    if trained is None:
        return []
    a, b = trained.to_dict(), evaluated.to_dict()
    return [f"{sec}.{key} {a[sec][key]!r} -> {b[sec][key]!r}"
            for sec in sections for key in a[sec] if a[sec][key] != b[sec][key] and (sec, key) not in PROTOCOL_KEYS]


def resolve_checkpoints(paths: list[str]) -> list[str]:
    """``--checkpoint``'s files (a directory: its newest ``model_<it>.pt``); a bad one is a ConfigError naming it."""
    from warpcrowd.checkpoint import CheckpointError, resolve_policy_path

    out = []
    for path in paths:
        try:
            out.append(resolve_policy_path(path))
        except CheckpointError as e:
            raise ConfigError(f"--checkpoint: {e}") from None
    return out


def ensemble_cfg(checkpoints: list[str]) -> WarpCrowdConfig | None:
    """The first checkpoint's stored config; the others (an ensemble's members) must have been trained in the same
    dynamics (robot, physics, contact model), else a ConfigError names the settings that differ."""
    first = checkpoint_cfg(checkpoints[0])
    for path in checkpoints[1:]:
        differences = training_differences(checkpoint_cfg(path), first) if first is not None else []
        if differences:
            raise ConfigError(f"--checkpoint: ensemble member {path!r} was trained in other dynamics than "
                              f"{checkpoints[0]!r} (member -> first): " + "; ".join(differences))
    return first


def run_config(args, checkpoints: list[str], verb: str, adjust=None) -> tuple[WarpCrowdConfig, list[str]]:
    """The config a command runs ``checkpoints`` (none: a baseline) in, and its differences from their training:
    :func:`protocol_base` of :func:`ensemble_cfg`, the common flags over it (``cli.config_from_args``), then
    ``adjust(cfg)`` (the command's own flags), then ``--set``. A dynamics or crowd setting that differs from
    training is named on stderr ("{verb} in other dynamics ...", "{verb} in another crowd ...") and returned."""
    from warpcrowd.cli import apply_overrides, config_from_args

    trained = ensemble_cfg(checkpoints) if checkpoints else None
    cfg = config_from_args(args, protocol_base(trained))
    if adjust is not None:
        adjust(cfg)
    apply_overrides(cfg, args.set)
    differences = training_differences(trained, cfg)
    if differences:
        print(f"[warpcrowd] note: {verb} in other dynamics than the checkpoint was trained in (trained -> {verb}): "
              + "; ".join(differences) + ". Pass the flags or --set to match them.", file=sys.stderr)
    crowd = training_differences(trained, cfg, CROWD_SECTIONS)
    if crowd:
        print(f"[warpcrowd] note: {verb} in another crowd than the checkpoint was trained in (trained -> {verb}): "
              + "; ".join(crowd) + ". The protocol's crowd is the same for every method; --set crowd.* changes it.",
              file=sys.stderr)
    return cfg, differences + crowd
