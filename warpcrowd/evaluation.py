"""The paper's evaluation protocol on batched worlds: trial grid, metrics, failure attribution, Table 1.

Protocol (paper, DESIGN.md): 360 trials over crowd densities 0.0 to 1.6 persons/m^2; success = the 130 N
threshold was never exceeded (a time-out without a violation, e.g. stopping where no safe path exists, is a
success); time to completion over the trials that reached the goal; Table 1 for the bins <1.0, =1.0, >1.0.

Trial grid (:func:`trial_grid`; documented in docs/metrics.md). Nine levels ``DENSITY_LEVELS_PPM2`` =
0.0, 0.2, ..., 1.6; trial ``k`` (k = 0, 1, ...) gets

* density level ``LEVEL_ORDER[k % 9]`` (0.0, 1.6, 1.0, 0.4, 1.2, 0.6, 0.2, 1.4, 0.8): any first ``N``
  trials spread over the range and 360 trials give 40 per level;
* replica ``j = k // 9``, hallway ``layout = j % L``, start/goal/A* path ``episode =
  default_rng([seed, j]).integers(E)``: the same hallway and start at every density of a replica
  (a paired design: densities differ only by the crowd);
* crowd draw ``rng_key = default_rng([seed, k, 1]).integers(2**31 - 1)``, pinned in the reset kernel, so
  trial ``k`` draws the same crowd in whatever world slot or wave it runs.

Trials run in waves of ``env.num_envs`` worlds (:func:`evaluate`); a world's data counts only until its
first episode end (the env auto-resets finished worlds; what follows is ignored). All metrics are
accumulated on the device in torch; the host sees one small copy per wave.

Metrics (precise definitions, units: docs/metrics.md) per trial: num_standing and num_inattentive (the people of each
crowd class the reset drew, :func:`person_class`'s order), success, reached_goal, time_to_goal_s,
peak_force_N, p95_force_N, contacts, contact, time_in_contact_s, impulse_Ns, region_force_ratio,
max_simultaneous_contacts, freezing_rate, path_length_m, path_length_ratio, min_distance_m,
intrusion_time_s, collision_course_time_s, jerk_rms_mps3, failure_cause, failure_part, hit_part_last_seen_s,
and for violations violation_initiator, robot_approach_mps, person_approach_mps, robot_speed_at_violation_mps
(:func:`contact_approach`), violation_bearing_deg and violation_sector (:func:`contact_bearing`), hit_person
(``attentive`` / ``inattentive`` / ``standing``: the crowd-model class of the person who took the violating
force, :func:`person_class`), and cmd_toward_after_seen_mps and cmd_toward_at_violation_mps (the command's speed
toward the hit person just after the hit part was last in view and at the violation, :func:`speed_toward`).

Failure attribution for trials with a violation (:func:`classify_failure`): ``sensing`` when the body part
that took the violating force had no sample point inside any camera's frustum at the control step before
the violation (:func:`points_in_camera_view`, occlusion ignored), ``mechanical`` when the controller
commanded a stop or a reversal in the 1 s before the contact started (:func:`commanded_stop_or_reversal`),
else ``other``; ``hit_part_last_seen_s`` says when the hit part was last in view (searched 2 s back).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch
import warp as wp
from tensordict import TensorDict

from kernels.contact import REGION_NAMES, REGION_PAIN_THRESHOLD_N
from kernels.crowd import FLAG_INATTENTIVE, FLAG_STANDING
from warpcrowd.planner import PathGeometry
from warpcrowd.rewards import APPROACH_SAFE_SPEED_MPS, BLIND_SAFE_SPEED_MPS, collision_course_speed
from warpcrowd.sensors import CameraRig, camera_pose, heading_in_view
from warpcrowd.world import PED_FOOTPRINT_RADIUS_M

# ------------------------------------------------------------------------------------------- protocol

DENSITY_LEVELS_PPM2: tuple[float, ...] = tuple(round(0.2 * i, 1) for i in range(9))
LEVEL_ORDER: tuple[int, ...] = (0, 8, 5, 2, 6, 3, 1, 7, 4)   # indices into DENSITY_LEVELS_PPM2
PAPER_NUM_TRIALS = 360
BINS: tuple[str, ...] = ("<1.0", "=1.0", ">1.0")
PAPER_TABLE1 = {
    "<1.0": {"success": 0.96, "time_mean_s": 11.28, "time_std_s": 2.32},
    "=1.0": {"success": 0.90, "time_mean_s": 13.25, "time_std_s": 5.37},
    ">1.0": {"success": 0.73, "time_mean_s": 16.32, "time_std_s": 6.94},
}

# metric constants (docs/metrics.md)
STOP_SPEED_MPS = 0.05            # "stopped" for the freezing rate
BLIND_MOTION_MIN_SPEED_MPS = BLIND_SAFE_SPEED_MPS  # "moving" for the blind-motion rate (0.2 m/s), as the reward
FREE_PATH_LOOKAHEAD_M = 1.0      # free path: no person in the robot-wide corridor this far beyond the rim
FREE_PATH_SAMPLE_M = 0.1         # corridor centre-line sampling step
INTIMATE_ZONE_M = 0.45           # Hall's intimate distance, from the robot's surface
MECH_WINDOW_S = 1.0              # commands inspected before the contact onset
MECH_STOP_FRACTION = 0.10        # commanded speed below this fraction of the top speed = stop
MECH_REVERSAL_DEG = 90.0         # commanded direction this far from the current velocity = reversal
MECH_MIN_SPEED_MPS = 0.05        # a reversal needs a current velocity to reverse
SEEN_LOOKBACK_S = 2.0            # how far back the hit part's last time in view is searched
SLAB_SAMPLES_Z = 9               # sensing test: sample heights along the part's axis in the robot's slab
SLAB_SAMPLES_AZ = 12             # ... and azimuths on its surface
FAILURE_CAUSES: tuple[str, ...] = ("sensing", "mechanical", "other")


def density_bin(density_ppm2: float) -> str:
    """Table 1 bin of a density level: '<1.0', '=1.0' or '>1.0'."""
    if abs(density_ppm2 - 1.0) < 1e-6:
        return "=1.0"
    return "<1.0" if density_ppm2 < 1.0 else ">1.0"


def level_key(density_ppm2: float) -> str:
    return f"{density_ppm2:.1f}"


@dataclass(frozen=True)
class TrialSpec:
    """What pins one trial: its index, density [persons/m^2], hallway, episode and crowd draw."""

    trial: int
    density_ppm2: float
    layout: int
    episode: int
    rng_key: int


def trial_grid(num_trials: int, seed: int, num_layouts: int, episodes_per_layout: int,
               levels: Sequence[float] = DENSITY_LEVELS_PPM2,
               level_order: Sequence[int] = LEVEL_ORDER) -> list[TrialSpec]:
    """The first ``num_trials`` trials of the grid (module docstring); trial k depends only on (seed, k)."""
    if num_trials < 1:
        raise ValueError(f"num_trials must be >= 1, got {num_trials}")
    if num_layouts < 1 or episodes_per_layout < 1:
        raise ValueError("need at least one layout and one episode per layout")
    if sorted(level_order) != list(range(len(levels))):
        raise ValueError(f"level_order {list(level_order)} must be a permutation of range({len(levels)})")
    out = []
    nl = len(levels)
    for k in range(num_trials):
        j = k // nl
        episode = int(np.random.default_rng([int(seed), j]).integers(episodes_per_layout))
        key = int(np.random.default_rng([int(seed), k, 1]).integers(2**31 - 1))
        out.append(TrialSpec(k, float(levels[level_order[k % nl]]), j % num_layouts, episode, key))
    return out


# -------------------------------------------------------------------------------------- policy loading


def load_policy(checkpoint_path: str | os.PathLike, env) -> Callable[[TensorDict], torch.Tensor]:
    """Deterministic inference policy ``obs -> actions (N, 3)`` of a warpcrowd checkpoint, on ``env.device``.

    The checkpoint is read with ``warpcrowd.checkpoint.load_checkpoint`` (``weights_only=True``; a pickle
    with code is refused, nothing in it runs). The actor is rebuilt from the runner config stored in
    ``infos["runner_cfg"]`` (or ``make_runner_cfg`` of the stored / default train config), checked against
    the state dict (a mismatch names the parameter) and run under ``torch.inference_mode()`` with the
    distribution's deterministic output (the mean). An exported TorchScript ``policy.pt`` (from
    ``warpcrowd.policy.export_policy``, with its ``warpcrowd_io.json``) is accepted too. Every failure is a
    :class:`~warpcrowd.checkpoint.CheckpointError` naming the file.
    """
    from warpcrowd.checkpoint import CheckpointError, check_state_dict, load_checkpoint, stored_warpcrowd_cfg
    from warpcrowd.config import TrainConfig
    from warpcrowd.policy import build_actor, make_runner_cfg

    path = os.fspath(checkpoint_path)
    dev = env.device
    if _is_torchscript(path):
        return _load_torchscript_policy(path, env)
    state = load_checkpoint(path, map_location=dev, required_keys=("actor_state_dict",))
    infos = state.get("infos") if isinstance(state.get("infos"), dict) else {}
    runner_cfg = infos.get("runner_cfg")
    if not isinstance(runner_cfg, dict) or "actor" not in runner_cfg:
        train = (stored_warpcrowd_cfg(state) or {}).get("train")
        try:
            runner_cfg = make_runner_cfg(TrainConfig(**train) if isinstance(train, dict) else TrainConfig())
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"checkpoint {path!r}: stored train config is unusable ({e})") from e
    obs = env.get_observations()
    try:
        actor = build_actor(obs, runner_cfg, env.num_actions)
    except (KeyError, TypeError, ValueError, RuntimeError, ImportError, AttributeError) as e:
        raise CheckpointError(f"checkpoint {path!r}: cannot rebuild the actor from its runner config "
                              f"({type(e).__name__}: {e})") from e
    check_state_dict(actor, state["actor_state_dict"], what="actor", path=path)
    actor.load_state_dict(state["actor_state_dict"])
    actor.to(dev).eval()

    def policy(o: TensorDict) -> torch.Tensor:
        with torch.inference_mode():
            a = actor(o, stochastic_output=False)
        return a.clone()

    policy.actor = actor  # type: ignore[attr-defined]
    return policy


def _is_torchscript(path: str) -> bool:
    """A TorchScript archive holds a ``code/`` folder; a ``torch.save`` checkpoint does not."""
    import zipfile

    if not os.path.isfile(path) or not zipfile.is_zipfile(path):
        return False
    try:
        with zipfile.ZipFile(path) as z:
            return any("/code/" in n for n in z.namelist())
    except (zipfile.BadZipFile, OSError):
        return False


def _jit_load(path: str, dev):
    """(module, its ``warpcrowd_io.json`` as a dict) of an exported TorchScript policy."""
    from warpcrowd.checkpoint import CheckpointError

    import warnings

    extra = {"warpcrowd_io.json": ""}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)   # torch 2.13 deprecates torch.jit
            module = torch.jit.load(path, map_location=dev, _extra_files=extra)
    except (RuntimeError, ValueError, OSError) as e:
        raise CheckpointError(f"checkpoint {path!r}: not a loadable TorchScript file ({e})") from e
    if not extra["warpcrowd_io.json"]:
        raise CheckpointError(f"checkpoint {path!r}: TorchScript file without warpcrowd_io.json; export it with "
                              "warpcrowd.policy.export_policy")
    try:
        return module, json.loads(extra["warpcrowd_io.json"])
    except json.JSONDecodeError as e:
        raise CheckpointError(f"checkpoint {path!r}: its warpcrowd_io.json is not JSON ({e})") from e


def exported_io(path: str | os.PathLike) -> dict:
    """The input layout an exported TorchScript policy was saved with (``warpcrowd.policy.actor_io``), and,
    where the export recorded it, the run's config as ``warpcrowd_cfg``."""
    return _jit_load(os.fspath(path), "cpu")[1]


def _load_torchscript_policy(path: str, env):
    from warpcrowd.policy import check_exported_io, split_actor_obs

    dev = env.device
    module, io = _jit_load(path, dev)
    check_exported_io(io, env.get_observations(), path)   # at load, naming the file: camera or history mismatch
    module.eval()

    def policy(o: TensorDict) -> torch.Tensor:
        with torch.inference_mode():
            obs_1d, obs_2d = split_actor_obs(io, o)
            a = module(obs_1d.to(dev), [x.to(dev) for x in obs_2d])
        return a.clone()

    return policy


# ------------------------------------------------------------------------------- failure attribution


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by the unit quaternion q = (x, y, z, w)."""
    u, w = np.asarray(q[:3], np.float64), float(q[3])
    v = np.asarray(v, np.float64)
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def part_capsule(part_q: np.ndarray, part: int, geom) -> tuple[np.ndarray, float]:
    """World end points (2, 3) of a pedestrian part's capsule axis and its radius [m].

    ``part_q`` is the body's transform (px, py, pz, qx, qy, qz, qw); ``part`` 0 = torso, 1/2 = legs;
    ``geom`` a :class:`~warpcrowd.world.PedestrianGeometry`.
    """
    q = np.asarray(part_q, np.float64)
    if part == 0:
        oz, hh, r = geom.torso_offset_z, geom.torso_half_height, geom.torso_radius
    else:
        oz, hh, r = geom.leg_offset_z, geom.leg_half_height, geom.leg_radius
    local = np.array([[0.0, 0.0, oz - hh], [0.0, 0.0, oz + hh]])
    return q[:3] + np.stack([_quat_rotate(q[3:], p) for p in local]), float(r)


def _clip_to_slab(a: np.ndarray, b: np.ndarray, z0: float, z1: float):
    """Segment ab clipped to z in [z0, z1] (as kernels/contact.py), or None if it misses the slab."""
    dz = b[2] - a[2]
    if abs(dz) < 1e-9:
        return (a, b) if z0 <= a[2] <= z1 else None
    t0, t1 = (z0 - a[2]) / dz, (z1 - a[2]) / dz
    lo, hi = max(0.0, min(t0, t1)), min(1.0, max(t0, t1))
    if lo > hi:
        return None
    return a + (b - a) * lo, a + (b - a) * hi


def part_sample_points(part_q: np.ndarray, part: int, geom, slab_height_m: float,
                       n_z: int = SLAB_SAMPLES_Z, n_az: int = SLAB_SAMPLES_AZ) -> np.ndarray:
    """(M, 3) points on the surface of a part's capsule within the robot's height slab z in [0, H].

    ``n_z`` heights along the axis clipped to the slab, ``n_az`` azimuths on a horizontal ring of the
    capsule's radius at each height, plus the axis points. A part that misses the slab is sampled whole.
    """
    (a, b), r = part_capsule(part_q, part, geom)
    seg = _clip_to_slab(a, b, 0.0, float(slab_height_m))
    if seg is not None:
        a, b = seg
    t = np.linspace(0.0, 1.0, n_z)[:, None]
    axis = a[None, :] + (b - a)[None, :] * t
    phi = np.arange(n_az) * (2.0 * math.pi / n_az)
    ring = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], -1) * r
    surf = (axis[:, None, :] + ring[None, :, :]).reshape(-1, 3)
    return np.concatenate([axis, surf], axis=0)


def blind_motion(vel_xy_world: np.ndarray, yaw_rad: np.ndarray, rig: CameraRig,
                 min_speed_mps: float = BLIND_MOTION_MIN_SPEED_MPS) -> np.ndarray:
    """(T,) bool: steps at which the robot moves faster than ``min_speed_mps`` in a direction outside every
    camera's horizontal field of view (it drives where it does not look)."""
    v = np.asarray(vel_xy_world, np.float64).reshape(-1, 2)
    heading = np.arctan2(v[:, 1], v[:, 0]) - np.asarray(yaw_rad, np.float64).reshape(-1)
    yaws = np.array(rig.yaw_offsets_rad)
    return (np.linalg.norm(v, axis=1) > min_speed_mps) & ~heading_in_view(heading, yaws, 0.5 * rig.hfov_rad)


def _wrap_rad(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


LOOK_ANGLES = ("look_minus_motion", "look_minus_path", "motion_minus_path")   # look_angles_deg's keys


def _nearest_on_path(xy: np.ndarray, path_xy: np.ndarray):
    """For each robot position ``xy`` (T, 2): the index of the nearest segment of the polyline ``path_xy``
    (P >= 2, first of equals), the point of it nearest, and the segments' vectors (S, 2)."""
    p = np.asarray(path_xy, np.float64).reshape(-1, 2)
    x = np.asarray(xy, np.float64).reshape(-1, 2)
    # Not scenes_usd.layout.project_to_polyline + point_at_arclength: at a vertex those give the next segment's
    # direction, and this the nearest segment's (first of equals), for all T positions at once.
    a, d = p[:-1], np.diff(p, axis=0)                                         # segments (S, 2)
    dd = np.maximum((d * d).sum(1), 1e-12)
    t = np.clip(((x[:, None, :] - a[None]) * d[None]).sum(-1) / dd, 0.0, 1.0)   # (T, S)
    near = a[None] + t[..., None] * d[None]
    k = np.argmin(((x[:, None, :] - near) ** 2).sum(-1), axis=1)
    return k, near[np.arange(len(x)), k], d


def path_tangent_rad(xy: np.ndarray, path_xy: np.ndarray) -> np.ndarray:
    """(T,) direction [rad] of the path polyline ``path_xy`` (P, 2) at the point of it nearest each robot
    position ``xy`` (T, 2): the way the A* path runs where the robot is (after the trial, on the host)."""
    if len(np.asarray(path_xy).reshape(-1, 2)) < 2:
        return np.zeros(len(np.asarray(xy).reshape(-1, 2)))
    k, _, d = _nearest_on_path(xy, path_xy)
    return np.arctan2(d[k, 1], d[k, 0])


def path_offset_m(xy: np.ndarray, path_xy: np.ndarray) -> np.ndarray:
    """(T,) signed distance [m] of each robot position ``xy`` (T, 2) from the path polyline ``path_xy`` (P, 2),
    left of the path's direction positive: the side of the A* path the robot keeps (zeros without a path)."""
    x = np.asarray(xy, np.float64).reshape(-1, 2)
    if len(np.asarray(path_xy).reshape(-1, 2)) < 2:
        return np.zeros(len(x))
    k, near, d = _nearest_on_path(x, path_xy)
    r = x - near
    side = np.sign(d[k, 0] * r[:, 1] - d[k, 1] * r[:, 0])                     # z of (segment x offset)
    return side * np.linalg.norm(r, axis=1)


def look_angles_deg(vel_xy_world: np.ndarray, yaw_rad: np.ndarray, path_dir_rad: np.ndarray, rig: CameraRig,
                    min_speed_mps: float = BLIND_MOTION_MIN_SPEED_MPS) -> dict:
    """Medians [deg] over the moving steps (faster than ``min_speed_mps``) of where the robot looks and drives,
    counter-clockwise positive: ``look_minus_motion`` (the front camera's axis against the direction of
    travel; > 0: it looks left of where it drives), ``look_minus_path`` and ``motion_minus_path`` (against the
    A* path's direction where the robot is, ``path_dir_rad``). ``None`` each where the robot never moved."""
    v = np.asarray(vel_xy_world, np.float64).reshape(-1, 2)
    moving = np.linalg.norm(v, axis=1) > min_speed_mps
    if not moving.any():
        return dict.fromkeys(LOOK_ANGLES)
    look = np.asarray(yaw_rad, np.float64).reshape(-1) + rig.yaw_offsets_rad[0]
    motion = np.arctan2(v[:, 1], v[:, 0])
    path = np.asarray(path_dir_rad, np.float64).reshape(-1)
    med = lambda a: float(np.degrees(np.median(_wrap_rad(a)[moving])))  # noqa: E731
    return {"look_minus_motion": med(look - motion), "look_minus_path": med(look - path),
            "motion_minus_path": med(motion - path)}


def points_in_camera_view(points_world: np.ndarray, robot_pose: Sequence[float], rig: CameraRig) -> np.ndarray:
    """(M,) bool: points inside at least one camera's frustum and depth range (occlusion ignored).

    For every mount of ``rig`` (``CameraRig``: intrinsics and mounts), the point in the camera frame
    (right x, up y, forward z) is in view when ``min_range <= z <= max_range`` (the sensor's z-depth gate),
    ``|x| <= z tan(hfov / 2)`` and ``|y| <= z tan(vfov / 2)``. ``robot_pose`` = (x, y, yaw) [m, rad].
    """
    p = np.asarray(points_world, np.float64).reshape(-1, 3)
    tx, ty = math.tan(0.5 * rig.hfov_rad), math.tan(0.5 * rig.vfov_rad)
    seen = np.zeros(len(p), dtype=bool)
    for mount in rig.mounts:
        pos, rot = camera_pose(float(robot_pose[0]), float(robot_pose[1]), float(robot_pose[2]), mount)
        d = p - pos
        x, y, z = d @ rot[:, 0], d @ rot[:, 1], -(d @ rot[:, 2])
        seen |= (z >= rig.cfg.min_range_m) & (z <= rig.cfg.max_range_m) & (np.abs(x) <= z * tx) & (np.abs(y) <= z * ty)
    return seen


def hit_part(region: int, ped_q: np.ndarray, robot_xy: Sequence[float], geom, slab_height_m: float) -> int:
    """Which part (0 torso, 1/2 legs) took the peak force: legs for the leg regions (lower leg, thigh/knee,
    ids 0 and 1), then the leg whose axis (clipped to the robot's slab) passes nearest the robot's axis;
    the torso otherwise. ``ped_q`` (3, 7): the person's three body transforms at the violation."""
    if region not in (0, 1):
        return 0
    c = np.asarray(robot_xy, np.float64)[:2]
    best, best_d = 1, math.inf
    for part in (1, 2):
        (a, b), _ = part_capsule(ped_q[part], part, geom)
        seg = _clip_to_slab(a, b, 0.0, float(slab_height_m))
        if seg is None:
            continue
        sa, sb = seg[0][:2], seg[1][:2]
        d = sb - sa
        L2 = float(d @ d)
        t = 0.0 if L2 < 1e-12 else float(np.clip((c - sa) @ d / L2, 0.0, 1.0))
        dist = float(np.linalg.norm(sa + d * t - c))
        if dist < best_d:
            best, best_d = part, dist
    return best


def commanded_stop_or_reversal(cmd_vel: np.ndarray, vel: np.ndarray, max_speed_mps: float,
                               stop_fraction: float = MECH_STOP_FRACTION, reversal_deg: float = MECH_REVERSAL_DEG,
                               min_speed_mps: float = MECH_MIN_SPEED_MPS) -> bool:
    """Whether any command of a window was a stop or a reversal.

    ``cmd_vel`` (K, 2): the commanded world velocities ``v_d (cos theta_d, sin theta_d)`` [m/s] of K control
    steps; ``vel`` (K, 2): the robot's velocity when each command was issued. A stop: ``|v_d| < stop_fraction
    * max_speed``. A reversal: the robot moves (``|v| >= min_speed_mps``) and the commanded direction is
    more than ``reversal_deg`` from its velocity.
    """
    c = np.asarray(cmd_vel, np.float64).reshape(-1, 2)
    v = np.asarray(vel, np.float64).reshape(-1, 2)
    if len(c) == 0:
        return False
    cs, vs = np.linalg.norm(c, axis=1), np.linalg.norm(v, axis=1)
    stop = cs < stop_fraction * max_speed_mps
    cosang = (c * v).sum(1) / np.maximum(cs * vs, 1e-12)
    reverse = (~stop) & (vs >= min_speed_mps) & (cosang < math.cos(math.radians(reversal_deg)))
    return bool((stop | reverse).any())


def classify_failure(part_seen: bool, stop_or_reversal: bool) -> str:
    """'sensing' if the hit part was out of every camera's view, else 'mechanical' if a stop or reversal was
    commanded before the contact, else 'other' (sensing is checked first)."""
    if not part_seen:
        return "sensing"
    if stop_or_reversal:
        return "mechanical"
    return "other"


def attribute_failure(*, region: int, ped_q_before: np.ndarray, ped_q_at: np.ndarray, robot_pose_before,
                      robot_xy_at, cmd_window: np.ndarray, vel_window: np.ndarray, rig: CameraRig, geom,
                      robot_height_m: float, max_speed_mps: float) -> dict:
    """Failure cause of one violation from its inputs (all host arrays).

    ``ped_q_before`` / ``ped_q_at`` (3, 7): the hit person's body transforms at the step before the
    violation / at the violation; ``robot_pose_before`` (x, y, yaw) at the step before; ``robot_xy_at`` at the
    violation; ``cmd_window`` / ``vel_window`` (K, 2): the commands of the window and the velocities when
    they were issued. Returns ``{"cause", "part", "part_index", "part_seen", "stop_or_reversal"}``.
    """
    part = hit_part(int(region), np.asarray(ped_q_at), robot_xy_at, geom, robot_height_m)
    pts = part_sample_points(np.asarray(ped_q_before)[part], part, geom, robot_height_m)
    seen = bool(points_in_camera_view(pts, robot_pose_before, rig).any())
    stop = commanded_stop_or_reversal(cmd_window, vel_window, max_speed_mps)
    return {"cause": classify_failure(seen, stop), "part": ("torso", "leg", "leg")[part], "part_index": part,
            "part_seen": seen, "stop_or_reversal": stop}


def person_class(flags: int) -> str:
    """Crowd-model class of a person from its flags: ``standing`` (keeps its place; checked first),
    ``inattentive`` (walks without reacting to the robot) or ``attentive`` (walks and gives way to it)."""
    if flags & FLAG_STANDING:
        return "standing"
    return "inattentive" if flags & FLAG_INATTENTIVE else "attentive"


def contact_approach(robot_xy, robot_vel, ped_xy_prev, ped_xy, dt: float) -> dict:
    """Who closed the gap just before a violation: the robot's and the person's speed toward each other.

    ``robot_xy`` / ``ped_xy``: the robot's and the hit person's torso position (x, y) at the control step
    before the violation; ``ped_xy_prev`` the torso one step earlier (``dt`` seconds); ``robot_vel`` the
    robot's velocity at the step before. With ``n`` the unit vector from the robot to the person, the robot
    approaches at ``max(v_r . n, 0)`` and the person at ``max(-v_p . n, 0)``, ``v_p`` the person's finite-
    difference velocity; the ``initiator`` is whichever approached faster ("robot" on a tie). A person
    walking into a standing robot is "person": a controller can avoid it only by seeing it coming and
    moving away. Returns ``{"robot_approach_mps", "person_approach_mps", "robot_speed_mps", "initiator"}``.
    """
    p1 = np.asarray(ped_xy, np.float64)[:2]
    vr = np.asarray(robot_vel, np.float64)[:2]
    vp = (p1 - np.asarray(ped_xy_prev, np.float64)[:2]) / dt
    robot, person = max(speed_toward(robot_xy, vr, p1), 0.0), max(-speed_toward(robot_xy, vp, p1), 0.0)
    return {"robot_approach_mps": robot, "person_approach_mps": person, "robot_speed_mps": float(np.linalg.norm(vr)),
            "initiator": "robot" if robot >= person else "person"}


def speed_toward(robot_xy, vel, ped_xy) -> float:
    """A planar velocity's speed toward a person [m/s]: ``vel . n``, ``n`` the unit vector from the robot to the
    person's torso (x, y); negative when it leads away. :func:`contact_approach` applies it to the robot's and the
    person's velocities; the evaluation also to the robot's command just after it last saw the part it then hit
    and at the violation: the two alike tell a policy that saw the person and kept driving, the second smaller
    one that braked too late."""
    d = np.asarray(ped_xy, np.float64)[:2] - np.asarray(robot_xy, np.float64)[:2]
    n = d / max(float(np.linalg.norm(d)), 1e-9)
    return float(np.asarray(vel, np.float64)[:2] @ n)


BEARING_SECTORS: tuple[str, ...] = ("front", "side", "rear")


def contact_bearing(robot_pose, ped_xy) -> dict:
    """Where on the robot a violation came from: the hit person's bearing in the robot's body frame.

    ``robot_pose``: the robot's (x, y, yaw) and ``ped_xy`` the hit person's torso (x, y), both at the control
    step before the violation. The bearing is the angle from the body's heading (the axis the main camera
    looks along) to the person, counter-clockwise positive, in (-180, 180] degrees; the ``sector`` is
    ``front`` (|bearing| <= 45 deg), ``side`` (45-135 deg) or ``rear`` (> 135 deg). Together with the
    initiator it says whether a person walked into the robot where it looks or where it is blind.
    """
    x, y, yaw = (float(v) for v in np.asarray(robot_pose, np.float64)[:3])
    p = np.asarray(ped_xy, np.float64)[:2]
    ang = math.atan2(p[1] - y, p[0] - x) - yaw
    deg = math.degrees(math.atan2(math.sin(ang), math.cos(ang)))
    if deg == -180.0:
        deg = 180.0
    a = abs(deg)
    sector = "front" if a <= 45.0 else ("side" if a <= 135.0 else "rear")
    return {"bearing_deg": deg, "sector": sector}


# ------------------------------------------------------------------------------------------ rollouts


def _planar_pose(q: torch.Tensor) -> torch.Tensor:
    """(x, y, yaw) (M, 3) of transforms (M, 7)."""
    yaw = torch.atan2(2 * (q[:, 6] * q[:, 5] + q[:, 3] * q[:, 4]), 1 - 2 * (q[:, 4] ** 2 + q[:, 5] ** 2))
    return torch.stack([q[:, 0], q[:, 1], yaw], 1)


class _PreResetProbe:
    """Keeps a copy of the physics state taken just before the env's masked reset inside ``step``.

    ``WarpCrowdEnv.step`` resets finished worlds before it returns, so their final pose is gone by then; the
    probe wraps the instance's ``world.reset`` (a public method of ``CrowdWorld``) for the duration of an
    evaluation and copies ``state_0.body_q`` / ``body_qd`` first. Non-reset worlds are unchanged by the
    reset, so the copy is the end-of-step state of every world.
    """

    def __init__(self, world):
        self.world = world
        self.q = self.qd = None

    def __enter__(self):
        original = self.world.reset

        def reset(mask):
            self.q = wp.to_torch(self.world.state_0.body_q).clone()
            self.qd = wp.to_torch(self.world.state_0.body_qd).clone()
            return original(mask)

        self.world.reset = reset
        return self

    def __exit__(self, *exc):
        if "reset" in self.world.__dict__:
            del self.world.reset
        return False

    def take(self):
        q, qd = self.q, self.qd
        self.q = self.qd = None
        if q is None:  # an env that did not reset inside step: read the state itself
            q = wp.to_torch(self.world.state_0.body_q).clone()
            qd = wp.to_torch(self.world.state_0.body_qd).clone()
        return q, qd


def _as_numpy(x: torch.Tensor) -> np.ndarray:
    return x.detach().to("cpu").numpy()


def evaluate(env, policy: Callable[[TensorDict], torch.Tensor], specs: Sequence[TrialSpec], *,
             progress: bool = True, desc: str = "eval", example_trial: int | None = None) -> dict:
    """Run ``specs`` in waves of ``env.num_envs`` worlds with ``policy``; per-trial records (sorted by trial).

    Returns ``{"trials": [record, ...], "example_trajectory": {...} | None, "health": {...}}``; record keys
    are listed in docs/metrics.md. ``example_trial`` (a trial id of ``specs``) also records that trial's
    robot and crowd trajectories for the top-down plot.
    """
    from tqdm import tqdm

    N = env.num_envs
    specs = list(specs)
    bar = tqdm(total=len(specs), unit="trial", desc=desc, dynamic_ncols=True, disable=not progress)
    records: list[dict] = []
    example = None
    ctx = _EvalContext(env)
    try:
        with _PreResetProbe(env.world) as probe:
            for w0 in range(0, len(specs), N):
                wave = specs[w0:w0 + N]
                ex_slot = next((i for i, s in enumerate(wave) if s.trial == example_trial), None)
                recs, ex = ctx.run_wave(wave, policy, probe, bar, ex_slot)
                records.extend(recs)
                if ex is not None:
                    example = ex
    finally:
        bar.close()
    records.sort(key=lambda r: r["trial"])
    return {"trials": records, "example_trajectory": example, "health": env.health_counters()}


class _EvalContext:
    """Device tensors and constants of one env, reused by every wave."""

    def __init__(self, env):
        cfg = env.cfg
        self.env, self.cfg, self.dev = env, cfg, env.device
        w = env.world
        self.N, self.P = env.num_envs, w.max_peds
        self.dt = float(env.step_dt)
        self.T = int(env.max_episode_length)
        self.R, self.H = float(cfg.robot.radius_m), float(cfg.robot.height_m)
        self.v_max = float(cfg.robot.max_speed_mps)
        self.shield = getattr(env, "shield", None)                   # warpcrowd/shield.py, when enabled
        self.thr = float(cfg.contact.pain_threshold_N)
        self.goal_radius = float(cfg.task.goal_radius_m)
        self.geom_path = PathGeometry(env)
        self.rb = wp.to_torch(w.robot_body).long()
        self.fb = wp.to_torch(w.ped_first_body).long()
        self.rig = CameraRig(cfg.camera)
        k = int(math.ceil((self.R + FREE_PATH_LOOKAHEAD_M) / FREE_PATH_SAMPLE_M))
        self.corridor_offsets = torch.arange(k + 1, device=self.dev, dtype=torch.float32) * FREE_PATH_SAMPLE_M
        self.mech_steps = max(1, int(round(MECH_WINDOW_S / self.dt)))
        self.lookback = max(1, int(round(SEEN_LOOKBACK_S / self.dt)))

    # ---------------------------------------------------------------- per-step geometry
    def _ped_xy(self, q):
        return q[self.fb][..., :2]

    def _footprint_distance(self, xy, ped_xy, active):
        """Robot surface to person footprint [m] (N, P); +inf for inactive slots."""
        d = torch.linalg.norm(ped_xy - xy[:, None, :], dim=-1) - self.R - PED_FOOTPRINT_RADIUS_M
        return torch.where(active, d, torch.full_like(d, math.inf))

    def _free_path(self, xy, ped_xy, active, rows):
        """(N,) bool: no person's footprint overlaps the robot-wide corridor along the path ahead."""
        s, _ = self.geom_path.project(xy, rows)
        pts = self.geom_path.point_at(rows, s[:, None] + self.corridor_offsets[None, :])
        pts = torch.cat([xy[:, None, :], pts], dim=1)                               # (N, K, 2)
        d = torch.linalg.norm(ped_xy[:, :, None, :] - pts[:, None, :, :], dim=-1).amin(dim=2)
        blocked = active & (d < self.R + PED_FOOTPRINT_RADIUS_M)
        return ~blocked.any(dim=1)

    # ---------------------------------------------------------------- one wave
    def run_wave(self, wave: Sequence[TrialSpec], policy, probe: _PreResetProbe, bar, ex_slot):
        env, w, N, P, T, dev = self.env, self.env.world, self.N, self.P, self.T, self.dev
        n_real = len(wave)
        pad = [wave[-1]] * (N - n_real)                     # idle slots repeat the last trial, ignored
        full = list(wave) + pad
        obs = env.reset_trials(np.array([s.layout for s in full], np.int32),
                               np.array([s.episode for s in full], np.int32),
                               np.array([s.rng_key for s in full], np.int32),
                               np.array([s.density_ppm2 for s in full], np.float32))
        probe.q = probe.qd = None
        real = torch.zeros(N, dtype=torch.bool, device=dev)
        real[:n_real] = True
        rows = self.geom_path.rows().clone()
        active = wp.to_torch(w.ped_active).bool().clone()
        num_peds = _as_numpy(wp.to_torch(w.world_num_peds)).copy()
        crowd_classes = {k: _as_numpy(v) for k, v in env.crowd_class_counts().items() if k != "num_people"}
        lane_side = _as_numpy(wp.to_torch(w.world_lane_side)).copy()
        q0 = wp.to_torch(w.state_0.body_q).clone()
        f32 = dict(device=dev, dtype=torch.float32)
        # histories (rows 0..T; row s = after step s; row 0 = after the reset)
        pose_h = torch.zeros((T + 1, N, 3), **f32)
        vel_h = torch.zeros((T + 1, N, 2), **f32)
        cmd_h = torch.zeros((T + 1, N, 2), **f32)
        peak_h = torch.zeros((T + 1, N), **f32)
        ncon_h = torch.zeros((T + 1, N), dtype=torch.int32, device=dev)
        pose_h[0] = _planar_pose(q0[self.rb])
        ex_ped = torch.zeros((T + 1, P, 2), **f32) if ex_slot is not None else None
        if ex_ped is not None:
            ex_ped[0] = self._ped_xy(q0)[ex_slot]
        # accumulators
        alive = torch.ones(N, dtype=torch.bool, device=dev)
        end_step = torch.full((N,), T, dtype=torch.long, device=dev)
        z = lambda: torch.zeros(N, **f32)  # noqa: E731
        zi = lambda: torch.zeros(N, dtype=torch.long, device=dev)  # noqa: E731
        acc_peak, acc_imp = z(), z()
        acc_contact_steps, acc_onsets, acc_maxsim, acc_intr, acc_freeze = zi(), zi(), zi(), zi(), zi()
        acc_shield, acc_course = zi(), zi()
        acc_region = torch.zeros((N, len(REGION_NAMES)), **f32)
        acc_min = torch.full((N,), math.inf, **f32)
        violated = torch.zeros(N, dtype=torch.bool, device=dev)
        blowup = torch.zeros(N, dtype=torch.bool, device=dev)
        reached = torch.zeros(N, dtype=torch.bool, device=dev)
        viol_step = torch.full((N,), -1, dtype=torch.long, device=dev)
        viol_ped, viol_region, viol_flags = zi(), zi(), zi()
        flags = wp.to_torch(w.ped_flags).long()                     # set at reset, fixed over an episode
        # the last LOOKBACK + 1 states (ring by step), and the violated person's bodies over them
        K = self.lookback + 1
        ring = q0[None].repeat(K, 1, 1)
        cap_hist = torch.zeros((N, K, 3, 7), **f32)
        prev_in = torch.zeros((N, P), dtype=torch.bool, device=dev)
        parts = torch.arange(3, device=dev)
        goal = self.geom_path.goal(rows)
        pending = n_real
        with torch.no_grad():
            for s in range(1, T + 1):
                actions = policy(obs)
                obs, _, dones, _ = env.step(actions)
                q, qd = probe.take()
                run = alive.clone()
                blow = wp.to_torch(w.bad_world).bool()
                use = run & ~blow
                pose = _planar_pose(q[self.rb])
                vel = qd[self.rb][:, :2]
                peak = wp.to_torch(w.peak_force_N).clone()
                ncon = wp.to_torch(w.num_peds_in_contact).clone()
                pose_h[s], vel_h[s], cmd_h[s] = pose, vel, wp.to_torch(w.cmd_vel)
                peak_h[s], ncon_h[s] = torch.where(use, peak, 0.0), torch.where(use, ncon, 0)
                if ex_ped is not None:
                    ex_ped[s] = self._ped_xy(q)[ex_slot]
                # contact
                acc_peak = torch.maximum(acc_peak, torch.where(use, peak, 0.0))
                acc_imp = acc_imp + torch.where(use, wp.to_torch(w.impulse_Ns), 0.0)
                acc_contact_steps += (use & (ncon > 0)).long()
                acc_maxsim = torch.maximum(acc_maxsim, torch.where(use, ncon.long(), 0))
                acc_region = torch.maximum(acc_region, torch.where(use[:, None], wp.to_torch(w.region_peak_N), 0.0))
                ped_in = (wp.to_torch(w.ped_peak_N) > 0.0) & active
                acc_onsets += ((ped_in & ~prev_in).sum(1) * use).long()
                prev_in = ped_in
                # distances, freezing
                ped_xy = self._ped_xy(q)
                dmin = self._footprint_distance(pose[:, :2], ped_xy, active).amin(dim=1) if P else torch.full((N,), math.inf, **f32)
                acc_min = torch.minimum(acc_min, torch.where(use, dmin, math.inf))
                acc_intr += (use & (dmin < INTIMATE_ZONE_M)).long()
                if P:   # someone would touch the robot within 1 s at the present velocities (rewards.collision_course)
                    course = collision_course_speed(pose[:, :2], vel, ped_xy, qd[self.fb][..., :2], active,
                                                    self.R + PED_FOOTPRINT_RADIUS_M)
                    acc_course += (use & (course > APPROACH_SAFE_SPEED_MPS)).long()
                stopped = torch.linalg.norm(vel, dim=-1) < STOP_SPEED_MPS
                free = self._free_path(pose[:, :2], ped_xy, active, rows) if P else torch.ones(N, dtype=torch.bool, device=dev)
                acc_freeze += (use & stopped & free).long()
                if self.shield is not None:                         # the command of this step was scaled
                    acc_shield += (use & self.shield.last_active).long()
                # first violation: remember who, where, and the states around it
                viol = use & (peak > self.thr)
                first = viol & ~violated
                pp = wp.to_torch(w.peak_ped).long().clamp(min=0)
                bodies = self.fb.gather(1, pp[:, None])[:, 0][:, None] + parts[None, :]      # (N, 3)
                ring[s % K] = q
                order = (torch.arange(s - K + 1, s + 1, device=dev) % K).clamp(min=0)   # steps s-K+1 .. s
                hist = ring[:, bodies.reshape(-1)].view(K, N, 3, 7)[order].permute(1, 0, 2, 3)  # (N, K, 3, 7)
                cap_hist = torch.where(first[:, None, None, None], hist, cap_hist)
                viol_ped = torch.where(first, pp, viol_ped)
                viol_flags = torch.where(first, flags.gather(1, pp[:, None])[:, 0], viol_flags)
                viol_region = torch.where(first, wp.to_torch(w.peak_region).long(), viol_region)
                viol_step = torch.where(first, torch.full_like(viol_step, s), viol_step)
                violated |= viol
                blowup |= run & blow
                # episode ends
                ended = run & dones.bool()
                at_goal = torch.linalg.norm(pose[:, :2] - goal, dim=-1) < self.goal_radius
                reached |= ended & at_goal & ~blow & ~viol       # the env scores a violating arrival a violation
                end_step = torch.where(ended, torch.full_like(end_step, s), end_step)
                alive = run & ~ended
                left = int((alive & real).sum())
                bar.update(pending - left)
                pending = left
                if not bool(alive.any()):
                    break
        bar.update(pending)
        host = {k: _as_numpy(v) for k, v in dict(
            pose_h=pose_h, vel_h=vel_h, cmd_h=cmd_h, peak_h=peak_h, ncon_h=ncon_h, end_step=end_step,
            acc_peak=acc_peak, acc_imp=acc_imp, acc_contact_steps=acc_contact_steps, acc_onsets=acc_onsets,
            acc_maxsim=acc_maxsim, acc_region=acc_region, acc_min=acc_min, acc_intr=acc_intr, acc_course=acc_course,
            acc_freeze=acc_freeze, acc_shield=acc_shield, violated=violated, blowup=blowup, reached=reached,
            viol_step=viol_step, viol_ped=viol_ped, viol_region=viol_region, viol_flags=viol_flags, cap_hist=cap_hist).items()}
        recs = [self._record(spec, i, host, num_peds[i], lane_side[i], {k: int(v[i]) for k, v in crowd_classes.items()})
                for i, spec in enumerate(wave)]
        example = None
        if ex_slot is not None:
            example = self._example(wave[ex_slot], ex_slot, host, _as_numpy(ex_ped), _as_numpy(active[ex_slot]),
                                    recs[ex_slot])
        return recs, example

    # ---------------------------------------------------------------- host-side per-trial metrics
    def _record(self, spec: TrialSpec, i: int, h: dict, num_peds: int, lane_side: float, classes: dict) -> dict:
        env, dt = self.env, self.dt
        e = int(h["end_step"][i])
        xy = h["pose_h"][: e + 1, i, :2].astype(np.float64)
        vel = h["vel_h"][: e + 1, i].astype(np.float64)
        path_len = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
        violated, blow, reached = bool(h["violated"][i]), bool(h["blowup"][i]), bool(h["reached"][i])
        success = not violated and not blow           # a trial the NaN guard had to reset is no success
        peaks = h["peak_h"][1: e + 1, i].astype(np.float64)
        in_contact = h["ncon_h"][1: e + 1, i] > 0
        p95 = float(np.percentile(peaks[in_contact], 95)) if in_contact.any() else None
        if e >= 2:
            acc = np.diff(vel, axis=0) / dt
            jerk = np.diff(acc, axis=0) / dt
            jerk_rms = float(np.sqrt((jerk ** 2).sum(axis=1).mean()))
        else:
            jerk_rms = None
        ref = self._astar_reference_m(spec)
        dmin = float(h["acc_min"][i])
        region_peak = h["acc_region"][i].astype(np.float64)
        region_ratio = {n: float(region_peak[k] / REGION_PAIN_THRESHOLD_N[k]) for k, n in enumerate(REGION_NAMES)}
        free_area = float(env.world.layout_free_area_host[spec.layout])
        rec = {
            "trial": spec.trial, "density": spec.density_ppm2, "bin": density_bin(spec.density_ppm2),
            "seed": int(self.cfg.seed), "layout": spec.layout, "layout_name": env.layouts[spec.layout].name,
            "episode": spec.episode, "rng_key": spec.rng_key,
            "num_pedestrians": int(num_peds), "density_effective_ppm2": float(num_peds) / free_area,
            **classes,
            "traffic_side": "right" if lane_side > 0 else "left",
            "success": success, "reached_goal": reached,
            "time_to_goal_s": e * dt if reached else None,
            "episode_time_s": e * dt, "timeout": (not reached) and (not violated) and (not blow),
            "violation": violated, "violation_time_s": float(h["viol_step"][i]) * dt if violated else None,
            "physics_blowup": blow,
            "peak_force_N": float(h["acc_peak"][i]), "p95_force_N": p95,
            "contact": bool(h["acc_contact_steps"][i] > 0), "contacts": int(h["acc_onsets"][i]),
            "max_simultaneous_contacts": int(h["acc_maxsim"][i]),
            "time_in_contact_s": int(h["acc_contact_steps"][i]) * dt, "impulse_Ns": float(h["acc_imp"][i]),
            "region_force_ratio": region_ratio, "max_region_force_ratio": max(region_ratio.values()),
            "path_length_m": path_len, "astar_reference_m": ref,
            "path_length_ratio": path_len / ref if (reached and ref > 1e-6) else None,
            "min_distance_m": dmin if math.isfinite(dmin) else None,
            "intrusion_time_s": int(h["acc_intr"][i]) * dt,
            "collision_course_time_s": int(h["acc_course"][i]) * dt,
            "freezing_time_s": int(h["acc_freeze"][i]) * dt,
            "freezing_rate": int(h["acc_freeze"][i]) / max(e, 1),
            "shield_rate": int(h["acc_shield"][i]) / max(e, 1) if self.shield is not None else None,
            "blind_motion_rate": float(blind_motion(h["vel_h"][1: e + 1, i], h["pose_h"][1: e + 1, i, 2],
                                                    self.rig).mean()) if e >= 1 else None,
            **{f"{k}_deg": a for k, a in self._look_angles(spec, h, i, e).items()},
            **self._path_offsets(spec, h, i, e, lane_side),
            "jerk_rms_mps3": jerk_rms,
            "failure_cause": None, "failure_part": None, "hit_part_last_seen_s": None,
            "violation_initiator": None, "robot_approach_mps": None, "person_approach_mps": None,
            "robot_speed_at_violation_mps": None, "hit_person": None,
            "violation_bearing_deg": None, "violation_sector": None,
            "cmd_toward_after_seen_mps": None, "cmd_toward_at_violation_mps": None,
        }
        if violated and not blow:
            fa = self._attribute(i, h)
            rec["failure_cause"], rec["failure_part"] = fa["cause"], fa["part"]
            rec["hit_part_last_seen_s"] = fa["last_seen_s"]
            ap = fa["approach"]
            rec["violation_initiator"] = ap["initiator"]
            rec["robot_approach_mps"], rec["person_approach_mps"] = ap["robot_approach_mps"], ap["person_approach_mps"]
            rec["robot_speed_at_violation_mps"] = ap["robot_speed_mps"]
            rec["hit_person"] = person_class(int(h["viol_flags"][i]))
            rec["violation_bearing_deg"] = fa["bearing"]["bearing_deg"]
            rec["violation_sector"] = fa["bearing"]["sector"]
            rec["cmd_toward_after_seen_mps"] = fa["cmd_toward_after_seen_mps"]
            rec["cmd_toward_at_violation_mps"] = fa["cmd_toward_at_violation_mps"]
        return rec

    def _astar_path(self, spec: TrialSpec) -> np.ndarray:
        """(P, 2) the trial's A* path (the episode table's, not moved by ``task.lane_offset_m``) [m]."""
        ep = self.env.episodes
        return ep.path_xy[spec.layout, spec.episode, :int(ep.path_len[spec.layout, spec.episode])]

    def _look_angles(self, spec: TrialSpec, h: dict, i: int, e: int) -> dict:
        if e < 1:
            return dict.fromkeys(LOOK_ANGLES)
        path = self._astar_path(spec)
        pose = h["pose_h"][1: e + 1, i]
        return look_angles_deg(h["vel_h"][1: e + 1, i], pose[:, 2], path_tangent_rad(pose[:, :2], path), self.rig)

    def _path_offsets(self, spec: TrialSpec, h: dict, i: int, e: int, lane_side: float) -> dict:
        """The side of the A* path the robot keeps: the median over its moving steps of its signed offset
        (left positive), and the same toward the side the crowd keeps (right-hand traffic: right positive)."""
        moving = np.linalg.norm(h["vel_h"][1: e + 1, i].astype(np.float64), axis=1) > BLIND_MOTION_MIN_SPEED_MPS
        if not moving.any():                          # also e < 1: no steps
            return {"path_offset_m": None, "offset_to_traffic_side_m": None}
        off = float(np.median(path_offset_m(h["pose_h"][1: e + 1, i, :2], self._astar_path(spec))[moving]))
        return {"path_offset_m": off, "offset_to_traffic_side_m": -off if lane_side > 0 else off}

    def _astar_reference_m(self, spec: TrialSpec) -> float:
        """Arc length of the A* path from the start to where it first enters the goal radius [m]."""
        p = self._astar_path(spec).astype(np.float64)
        g = p[-1]
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        inside = np.linalg.norm(p - g, axis=1) < self.goal_radius
        k = int(np.argmax(inside))
        if k == 0:
            return 0.0
        a, b = p[k - 1], p[k]                         # a outside, b inside: solve |a + t (b - a) - g| = r
        d, f = b - a, a - g
        A, B, C = d @ d, 2 * f @ d, f @ f - self.goal_radius ** 2
        disc = max(B * B - 4 * A * C, 0.0)
        t = float(np.clip((-B - math.sqrt(disc)) / (2 * A), 0.0, 1.0)) if A > 1e-12 else 0.0
        return float(cum[k - 1] + t * seg[k - 1])

    def _attribute(self, i: int, h: dict) -> dict:
        sv = int(h["viol_step"][i])
        ncon = h["ncon_h"][:, i]
        onset = sv
        while onset > 1 and ncon[onset - 1] > 0:
            onset -= 1
        lo = max(1, onset - self.mech_steps + 1)
        steps = np.arange(lo, onset + 1)
        hist = h["cap_hist"][i]                           # (K, 3, 7): steps sv - K + 1 .. sv
        K = len(hist)
        out = attribute_failure(
            region=int(h["viol_region"][i]), ped_q_before=hist[K - 2], ped_q_at=hist[K - 1],
            robot_pose_before=h["pose_h"][sv - 1, i], robot_xy_at=h["pose_h"][sv, i, :2],
            cmd_window=h["cmd_h"][steps, i], vel_window=h["vel_h"][steps - 1, i], rig=self.rig,
            geom=self.env.world.geom, robot_height_m=self.H, max_speed_mps=self.v_max)
        # pre-impact approach speeds: the step before the violation and the one before that (torso = body 0)
        out["approach"] = contact_approach(h["pose_h"][sv - 1, i, :2], h["vel_h"][sv - 1, i], hist[max(K - 3, 0)][0, :2],
                                           hist[K - 2][0, :2], self.dt)
        out["bearing"] = contact_bearing(h["pose_h"][sv - 1, i], hist[K - 2][0, :2])
        # cmd_h[s] is the command the policy gave on the frame rendered after step s - 1
        out["cmd_toward_at_violation_mps"] = speed_toward(h["pose_h"][sv - 1, i, :2], h["cmd_h"][sv, i],
                                                            hist[K - 2][0, :2])
        out["last_seen_s"] = out["cmd_toward_after_seen_mps"] = None
        part = out["part_index"]
        for k in range(K - 2, -1, -1):                    # back from the step before the violation
            step = sv - K + 1 + k
            if step < 0:
                break
            pts = part_sample_points(hist[k][part], part, self.env.world.geom, self.H)
            if points_in_camera_view(pts, h["pose_h"][step, i], self.rig).any():
                out["last_seen_s"] = (sv - step) * self.dt
                out["cmd_toward_after_seen_mps"] = speed_toward(h["pose_h"][step, i, :2], h["cmd_h"][step + 1, i],
                                                                  hist[k][0, :2])
                break
        return out

    def _example(self, spec, i, h, ped_xy, active, rec) -> dict:
        env = self.env
        e = int(h["end_step"][i])
        lay = env.layouts[spec.layout]
        ep = env.episodes
        n = int(ep.path_len[spec.layout, spec.episode])
        r4 = lambda a: np.round(np.asarray(a, np.float64), 4).tolist()  # noqa: E731
        return {
            "trial": spec.trial, "density": spec.density_ppm2, "layout": spec.layout, "layout_name": lay.name,
            "episode": spec.episode, "dt_s": self.dt, "robot_radius_m": self.R,
            "pedestrian_radius_m": PED_FOOTPRINT_RADIUS_M, "goal_radius_m": self.goal_radius,
            "boxes": r4(lay.boxes), "path": r4(ep.path_xy[spec.layout, spec.episode, :n]),
            "goal": r4(ep.path_xy[spec.layout, spec.episode, n - 1]),
            "robot_xy": r4(h["pose_h"][: e + 1, i, :2]), "robot_yaw": r4(h["pose_h"][: e + 1, i, 2]),
            "pedestrians_xy": r4(np.transpose(ped_xy[: e + 1, active.astype(bool)], (1, 0, 2))),
            "success": rec["success"], "reached_goal": rec["reached_goal"],
            "violation_time_s": rec["violation_time_s"], "failure_cause": rec["failure_cause"],
        }


# ------------------------------------------------------------------------------------------ summaries


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def _median(xs):
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else None


def summarize(records: Sequence[dict]) -> dict:
    """Summary of a set of trial records (docs/metrics.md): the Table 1 keys plus the extra metrics."""
    n = len(records)
    if n == 0:
        return {"n": 0, "success": None, "time_mean_s": None, "time_std_s": None, "goal_rate": None}
    times = [r["time_to_goal_s"] for r in records if r["reached_goal"]]
    reached = [r for r in records if r["reached_goal"]]
    contact = [r for r in records if r["contact"]]
    viol = [r for r in records if r["violation"]]
    causes = {c: sum(1 for r in viol if r["failure_cause"] == c) for c in FAILURE_CAUSES}
    region = {name: [r["region_force_ratio"][name] for r in records] for name in REGION_NAMES}
    return {
        "n": n,
        "success": sum(r["success"] for r in records) / n,
        "time_mean_s": float(np.mean(times)) if times else None,
        "time_std_s": float(np.std(times, ddof=1)) if len(times) >= 2 else None,
        "goal_rate": len(reached) / n,
        "n_reached": len(reached),
        "violation_rate": len(viol) / n,
        "timeout_rate": sum(r["timeout"] for r in records) / n,
        "physics_blowups": sum(r["physics_blowup"] for r in records),
        "failure_causes": causes,
        # sensing failures split by whether the hit part had been in view in the 2 s before the violation
        "sensing_lost_from_view": sum(1 for r in viol if r["failure_cause"] == "sensing"
                                      and r.get("hit_part_last_seen_s") is not None),
        "sensing_unseen_2s": sum(1 for r in viol if r["failure_cause"] == "sensing"
                                 and r.get("hit_part_last_seen_s") is None),
        # who closed the gap just before each violation (contact_approach)
        "violation_initiator": {k: sum(1 for r in viol if r.get("violation_initiator") == k) for k in ("robot", "person")},
        # where on the robot each violation came from (contact_bearing), and who closed the gap there
        "violation_sector": {k: sum(1 for r in viol if r.get("violation_sector") == k) for k in BEARING_SECTORS},
        "violation_sector_person_initiated": {k: sum(1 for r in viol if r.get("violation_sector") == k
                                                     and r.get("violation_initiator") == "person")
                                              for k in BEARING_SECTORS},
        "robot_speed_at_violation_mean_mps": _mean([r.get("robot_speed_at_violation_mps") for r in viol]),
        # the crowd-model class of the person who took each violating force (person_class)
        "violation_hit_person": {k: sum(1 for r in viol if r.get("hit_person") == k)
                                 for k in ("attentive", "inattentive", "standing")},
        "contact_rate": len(contact) / n,
        "contacts_mean": _mean([r["contacts"] for r in records]),
        "time_in_contact_mean_s": _mean([r["time_in_contact_s"] for r in records]),
        "peak_force_mean_N": _mean([r["peak_force_N"] for r in records]),
        "peak_force_max_N": max(r["peak_force_N"] for r in records),
        "p95_force_mean_N": _mean([r["p95_force_N"] for r in contact]),
        "impulse_mean_Ns": _mean([r["impulse_Ns"] for r in records]),
        "max_simultaneous_contacts_mean": _mean([r["max_simultaneous_contacts"] for r in records]),
        "max_simultaneous_contacts_max": max(r["max_simultaneous_contacts"] for r in records),
        "region_force_ratio_mean": {k: _mean(v) for k, v in region.items()},
        "region_force_ratio_max": {k: max(v) for k, v in region.items()},
        "freezing_rate_mean": _mean([r["freezing_rate"] for r in records]),
        "shield_rate_mean": _mean([r.get("shield_rate") for r in records]),
        "blind_motion_rate_mean": _mean([r.get("blind_motion_rate") for r in records]),
        **{f"{k}_median_deg": _median([r.get(f"{k}_deg") for r in records])
           for k in LOOK_ANGLES},
        "path_length_ratio_mean": _mean([r["path_length_ratio"] for r in reached]),
        "path_offset_median_m": _median([r.get("path_offset_m") for r in records]),
        "offset_to_traffic_side_median_m": _median([r.get("offset_to_traffic_side_m") for r in records]),
        # share of the trials (with a value) whose robot kept to the crowd's side of its path
        "keeps_traffic_side_rate": _mean([None if r.get("offset_to_traffic_side_m") is None
                                          else float(r["offset_to_traffic_side_m"] > 0.0) for r in records]),
        "min_distance_mean_m": _mean([r["min_distance_m"] for r in records]),
        "intrusion_time_mean_s": _mean([r["intrusion_time_s"] for r in records]),
        "collision_course_time_mean_s": _mean([r.get("collision_course_time_s") for r in records]),
        "jerk_rms_mean_mps3": _mean([r["jerk_rms_mps3"] for r in records]),
        "num_pedestrians_mean": _mean([r["num_pedestrians"] for r in records]),
        "density_effective_mean_ppm2": _mean([r["density_effective_ppm2"] for r in records]),
    }


def summarize_all(records: Sequence[dict]) -> dict:
    """``{"bins": {'<1.0': ..., '=1.0': ..., '>1.0': ...}, "levels": {'0.0': ..., ...}, "all": ...}``."""
    bins = {b: summarize([r for r in records if r["bin"] == b]) for b in BINS}
    lv = sorted({r["density"] for r in records})
    levels = {level_key(d): summarize([r for r in records if abs(r["density"] - d) < 1e-9]) for d in lv}
    return {"bins": bins, "levels": levels, "all": summarize(records)}


def _fmt_pct(x):
    return "   -  " if x is None else f"{100 * x:5.1f} %"


def _fmt_time(m, s):
    if m is None:
        return "      -       "
    return f"{m:6.2f} ({s:5.2f})" if s is not None else f"{m:6.2f} (  -  )"


def format_table(summary: dict, title: str = "") -> str:
    """Table 1 of the paper (success, time to completion mean (sigma)) with the paper's numbers beside."""
    lines = []
    if title:
        lines.append(title)
    hdr = (f"{'Density (p/m^2)':<16}| {'Success':>8} | {'Time to completion (s)':>22} | {'Goal rate':>9} | "
           f"{'n':>4} | {'causes s/m/o':>12} || {'paper success':>13} | {'paper time':>14}")
    lines += [hdr, "-" * len(hdr)]
    for b in BINS:
        s, p = summary["bins"][b], PAPER_TABLE1[b]
        fc = s.get("failure_causes") or {}
        causes = f"{fc.get('sensing', 0)}/{fc.get('mechanical', 0)}/{fc.get('other', 0)}" if s["n"] else "-"
        lines.append(f"{b:<16}| {_fmt_pct(s['success']):>8} | {_fmt_time(s['time_mean_s'], s['time_std_s']):>22} | "
                     f"{_fmt_pct(s['goal_rate']):>9} | {s['n']:>4} | {causes:>12} || "
                     f"{100 * p['success']:11.0f} % | {p['time_mean_s']:6.2f} ({p['time_std_s']:.2f})")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------ json


def to_jsonable(x):
    """Plain JSON data: numpy scalars to Python, non-finite floats to None, tuples to lists."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, TrialSpec):
        return asdict(x)
    return x


def write_json_atomic(obj: dict, path: str) -> str:
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        json.dump(to_jsonable(obj), f, indent=1, allow_nan=False)
        f.write("\n")
    os.replace(tmp, path)
    return path


def versions() -> dict:
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name, dist in (("torch", "torch"), ("warp", "warp-lang"), ("newton", "newton"), ("rsl_rl", "rsl-rl-lib"),
                       ("numpy", "numpy"), ("warpcrowd", "warpcrowd")):
        try:
            out[name] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out
