"""Typed configuration for warpcrowd: one tree of plain dataclasses (scene, crowd, robot, camera, task, train).

Every field carries its unit in the name or the comment. ``validate()`` checks every value against its
allowed range and raises :class:`ConfigError` naming the field, the value and the range; it is called
by ``__post_init__`` so an invalid config can never be constructed. Defaults are the paper's numbers
(see DESIGN.md) unless a comment says where a value comes from.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from dataclasses import dataclass, field
from typing import Any, ClassVar


class ConfigError(ValueError):
    """An out-of-range or malformed configuration value. The message names the field and its range."""


def _short(value: Any) -> str:
    """``repr(value)``, cut short when long (a 400-digit integer from --set)."""
    r = repr(value)
    return r if len(r) <= 60 else f"{r[:40]}...({len(r)} characters)"


def _check(name: str, value: Any, lo: float | None = None, hi: float | None = None, *, lo_open=False,
           hi_open=False, integer=False) -> None:
    if integer and (isinstance(value, bool) or not isinstance(value, int)):
        raise ConfigError(f"{name} must be an integer, got {_short(value)}")
    if not integer and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise ConfigError(f"{name} must be a number, got {_short(value)}")
    if isinstance(value, float) and not math.isfinite(value):   # an int is finite (and may be too big for a float)
        raise ConfigError(f"{name} must be finite, got {value!r}")
    lo_s = "-inf" if lo is None else f"{lo}"
    hi_s = "inf" if hi is None else f"{hi}"
    rng = f"{'(' if lo_open else '['}{lo_s}, {hi_s}{')' if hi_open else ']'}"
    bad = (lo is not None and (value <= lo if lo_open else value < lo)) or \
          (hi is not None and (value >= hi if hi_open else value > hi))
    if bad:
        raise ConfigError(f"{name}={_short(value)} is out of range; allowed {rng}")


def json_value(f: dataclasses.Field, value: Any) -> Any:
    """A JSON value for config field ``f`` (a --config file, a checkpoint's config, --set): an int where a float
    is wanted becomes a float, and a list where a tuple is wanted (JSON has no tuples) a tuple: of ints for
    ``tuple[int, ...]`` fields, of floats otherwise."""
    def num(x):
        if isinstance(x, int) and not isinstance(x, bool):
            try:
                return float(x)
            except OverflowError:                   # too big for a float: validate() reports it out of range
                return x
        return x

    typ = str(f.type)                               # a string: this module uses postponed annotations
    if typ.startswith("float"):
        return num(value)
    if typ.startswith("tuple[int") and isinstance(value, list):
        return tuple(value)                         # layer widths stay integers (validate() rejects 64.0)
    if typ.startswith("tuple") and isinstance(value, list):
        return tuple(num(x) for x in value)
    return value


def _check_bool(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        hint = ""
        if isinstance(value, str) and value.strip().lower() in ("true", "false"):
            hint = f" (a string; write it in lower case, as JSON: {name}={value.strip().lower()})"
        raise ConfigError(f"{name} must be true or false, got {_short(value)}{hint}")


def _check_str(name: str, value: Any, allowed=None, *, none_ok=False) -> None:
    """``value`` is a string (or None where ``none_ok``), one of ``allowed`` if given."""
    if value is None and none_ok:
        return
    if not isinstance(value, str):
        raise ConfigError(f"{name} must be a string{' or null' if none_ok else ''}, got {_short(value)} "
                          f"({type(value).__name__})")
    if allowed is not None and value not in allowed:
        raise ConfigError(f"{name}={value!r} is unknown; allowed " + ", ".join(repr(k) for k in allowed))


def _check_list(name: str, value: Any, what: str) -> None:
    """``value`` is a list (or tuple) of ``what``; a lone string gets the JSON list to write instead."""
    if not isinstance(value, (list, tuple)):
        hint = f" (as JSON: {name}={json.dumps([value])})" if isinstance(value, str) else ""
        raise ConfigError(f"{name} must be a list of {what}, got {_short(value)} ({type(value).__name__}){hint}")


def _check_range_pair(name: str, value: Any, lo: float, hi: float) -> None:
    """``value`` is a (low, high) pair, a list or tuple of two, with lo <= low <= high <= hi."""
    if not (isinstance(value, (tuple, list)) and len(value) == 2):
        raise ConfigError(f"{name}={_short(value)} must be (low, high), as JSON e.g. {name}=[0.5, 1.5]")
    _check(f"{name}[0]", value[0], lo, hi)
    _check(f"{name}[1]", value[1], value[0], hi)


class _Validated:
    def __post_init__(self):
        self.validate()

    def validate(self) -> None:  # overridden
        pass

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class SceneConfig(_Validated):
    """Hallway set. Stages are generated (seeded) into ``stage_dir`` or read from ``stage_paths``."""

    num_layouts: int = 16                 # distinct hallway stages shared by all worlds
    layout_seed: int = 0                  # generator seed of the hallway set
    stage_dir: str | None = None          # where generated .usda stages are written/read (None: a cache dir)
    stage_paths: list[str] = field(default_factory=list)   # explicit stages (overrides generation)
    max_boxes: int = 24                   # static box slots per world (walls, pillars, benches)
    grid_resolution_m: float = 0.1        # occupancy grid cell size for the planner [m]

    def validate(self):
        _check("scene.num_layouts", self.num_layouts, 1, 4096, integer=True)
        _check("scene.layout_seed", self.layout_seed, 0, 2**31 - 1, integer=True)
        _check("scene.max_boxes", self.max_boxes, 4, 256, integer=True)
        _check("scene.grid_resolution_m", self.grid_resolution_m, 0.02, 0.5)
        _check_str("scene.stage_dir", self.stage_dir, none_ok=True)
        _check_list("scene.stage_paths", self.stage_paths, "paths of .usda stages")
        for k, path in enumerate(self.stage_paths):
            _check_str(f"scene.stage_paths[{k}]", path)


@dataclass
class PedestrianBodyConfig(_Validated):
    """Adult pedestrian: torso capsule on a planar root, two leg capsules on soft 2-axis hips.

    Proportions from Winter, *Biomechanics and Motor Control of Human Movement* (4th ed., 2009), Table 4.1
    for a 1.75 m, 75 kg adult: legs (thigh + shank + foot) 16.1 % of mass each, trunk+head+arms 67.8 %.
    """

    mass_kg: float = 75.0
    hip_height_m: float = 0.90
    torso_radius_m: float = 0.17          # shoulder half-width ~0.2 m, chest depth ~0.25 m
    torso_half_height_m: float = 0.28     # torso cylinder part; top of head ~1.75 m with radius
    leg_radius_m: float = 0.07
    hip_offset_m: float = 0.10            # lateral distance of each hip from the body axis
    hip_stiffness_Nm_per_rad: float = 400.0   # soft hips: a 100 N push at knee height bends ~7 deg
    hip_damping_Nms_per_rad: float = 40.0
    lean_stiffness_Nm_per_rad: float = 1500.0  # torso lean about the pelvis (ankle/hip strategy lumped)
    lean_damping_Nms_per_rad: float = 150.0
    hip_limit_rad: float = 0.6

    def validate(self):
        _check("pedestrian.mass_kg", self.mass_kg, 20.0, 200.0)
        _check("pedestrian.hip_height_m", self.hip_height_m, 0.4, 1.3)
        _check("pedestrian.torso_radius_m", self.torso_radius_m, 0.05, 0.4)
        _check("pedestrian.torso_half_height_m", self.torso_half_height_m, 0.05, 0.6)
        _check("pedestrian.leg_radius_m", self.leg_radius_m, 0.02, 0.2)
        _check("pedestrian.hip_offset_m", self.hip_offset_m, 0.0, 0.3)
        _check("pedestrian.hip_stiffness_Nm_per_rad", self.hip_stiffness_Nm_per_rad, 0.0, 1e6, lo_open=True)
        _check("pedestrian.hip_damping_Nms_per_rad", self.hip_damping_Nms_per_rad, 0.0, 1e5)
        _check("pedestrian.lean_stiffness_Nm_per_rad", self.lean_stiffness_Nm_per_rad, 0.0, 1e6, lo_open=True)
        _check("pedestrian.lean_damping_Nms_per_rad", self.lean_damping_Nms_per_rad, 0.0, 1e5)
        _check("pedestrian.hip_limit_rad", self.hip_limit_rad, 0.05, 1.5)


# crowd.traffic_side -> the chance an episode's walkers keep left
TRAFFIC_SIDES = {"right": 0.0, "left": 1.0, "random": 0.5}


@dataclass
class CrowdConfig(_Validated):
    """Social force crowd (Helbing & Molnar 1995; body terms of Helbing, Farkas & Vicsek 2000)."""

    max_pedestrians: int = 48             # fixed slots per world; unused ones are parked
    density_ppm2: float = 1.0             # persons per m^2 of free hallway area (training default)
    density_range_ppm2: tuple[float, float] | None = None   # per-episode uniform draw; overrides density
    desired_speed_mean_mps: float = 1.34  # Henderson 1971 / Helbing & Molnar
    desired_speed_std_mps: float = 0.26
    desired_speed_min_mps: float = 0.5
    desired_speed_max_mps: float = 2.0
    relaxation_time_s: float = 0.5
    # A, B: between Helbing & Molnar 1995 (m V0 / sigma = 75 * 2.1 / 0.3 = 525 N, sigma = 0.3 m) and HFV 2000
    # (2000 N, 0.08 m, a panicking crowd); chosen on Weidmann's fundamental diagram (tests/test_crowd.py)
    repulsion_strength_N: float = 1000.0  # A
    repulsion_range_m: float = 0.12       # B
    body_force_N_per_m: float = 1.2e5     # k in HFV 2000 (only on overlap; physics contacts also act)
    wall_repulsion_strength_N: float = 2000.0
    wall_repulsion_range_m: float = 0.08
    robot_repulsion_strength_N: float = 1000.0
    robot_repulsion_range_m: float = 0.3
    anisotropy: float = 0.3               # weight of interactions behind a pedestrian (lambda)
    standing_fraction: float = 0.2        # pedestrians standing/waiting (subway platform)
    inattentive_fraction: float = 0.2     # pedestrians that ignore the robot (phones, facing away)
    # A crowd mixed across episodes: each episode draws its share of inattentive walkers uniformly from
    # (low, high), from a random stream of its own (the layout, episode, density and every walker's other draws stay
    # as with a fixed share); overrides inattentive_fraction. None: every episode has inattentive_fraction.
    inattentive_fraction_range: tuple[float, float] | None = None
    bidirectional: bool = True            # two opposing streams along the hallway
    goal_reached_radius_m: float = 1.5    # walkers turn round this far before the end of their stream axis
    # Which half of their stream walkers keep to: "right" (right-hand traffic, Moussaid et al. 2009), "left"
    # (the mirror image: the same crowd for a robot trained or tested where people keep left) or "random" (each
    # episode draws one of the two, evenly: a domain randomisation, so a policy cannot count on one side)
    traffic_side: str = "right"
    max_drive_force_N: float = 400.0      # cap on the self-driven force of one person

    def validate(self):
        _check("crowd.max_pedestrians", self.max_pedestrians, 0, 512, integer=True)
        _check("crowd.density_ppm2", self.density_ppm2, 0.0, 4.0)
        if self.density_range_ppm2 is not None:
            _check_range_pair("crowd.density_range_ppm2", self.density_range_ppm2, 0.0, 4.0)
        _check("crowd.desired_speed_mean_mps", self.desired_speed_mean_mps, 0.0, 3.0)
        _check("crowd.desired_speed_std_mps", self.desired_speed_std_mps, 0.0, 1.0)
        _check("crowd.desired_speed_min_mps", self.desired_speed_min_mps, 0.0, 3.0)
        _check("crowd.desired_speed_max_mps", self.desired_speed_max_mps, self.desired_speed_min_mps, 3.0)
        _check("crowd.relaxation_time_s", self.relaxation_time_s, 0.05, 5.0)
        for n in ("repulsion_strength_N", "wall_repulsion_strength_N", "robot_repulsion_strength_N"):
            _check(f"crowd.{n}", getattr(self, n), 0.0, 1e5)
        for n in ("repulsion_range_m", "wall_repulsion_range_m", "robot_repulsion_range_m"):
            _check(f"crowd.{n}", getattr(self, n), 0.0, 5.0, lo_open=True)
        _check("crowd.body_force_N_per_m", self.body_force_N_per_m, 0.0, 1e7)
        _check("crowd.anisotropy", self.anisotropy, 0.0, 1.0)
        _check("crowd.standing_fraction", self.standing_fraction, 0.0, 1.0)
        _check("crowd.inattentive_fraction", self.inattentive_fraction, 0.0, 1.0)
        if self.inattentive_fraction_range is not None:
            _check_range_pair("crowd.inattentive_fraction_range", self.inattentive_fraction_range, 0.0, 1.0)
        _check("crowd.goal_reached_radius_m", self.goal_reached_radius_m, 0.05, 5.0)
        _check("crowd.max_drive_force_N", self.max_drive_force_N, 0.0, 1e4, lo_open=True)
        _check_bool("crowd.bidirectional", self.bidirectional)
        _check_str("crowd.traffic_side", self.traffic_side, TRAFFIC_SIDES)

    @property
    def inattentive_bounds(self) -> tuple[float, float]:
        """(low, high) of the per-episode draw of the inattentive share (low == high: no draw)."""
        lo, hi = self.inattentive_fraction_range or (self.inattentive_fraction,) * 2
        return float(lo), float(hi)

    @property
    def left_traffic_prob(self) -> float:
        """The chance that an episode's crowd keeps left: what ``kernels.resets.reset_worlds`` draws each world's
        lane side (+1 right, -1 left; ``World.world_lane_side``) with."""
        return TRAFFIC_SIDES[self.traffic_side]


@dataclass
class RobotConfig(_Validated):
    """Bumpybot-like omnidirectional base (a round base with torque-sensing omni wheels).

    Values for an indoor service base of this class: radius 0.3 m and 0.5 m body height, 40 kg, top speed
    1.2 m/s (below a walking pedestrian's 1.34 m/s), 1.5 m/s^2 acceleration (comparable bases such as
    the Clearpath Ridgeback list 1.1 m/s, 40-135 kg; the paper gives no numbers). The drive saturates at
    ``max_force_N`` = mass * max_accel, which is what makes "mechanical failures" possible.
    The bumper is a foam skin: 3 N/mm, in series with the human body region's stiffness in contact.
    """

    radius_m: float = 0.30
    height_m: float = 0.50
    mass_kg: float = 40.0
    max_speed_mps: float = 1.2
    max_accel_mps2: float = 1.5
    max_yaw_rate_radps: float = 2.0
    max_yaw_accel_radps2: float = 6.0
    velocity_kp_per_s: float = 8.0        # PD on velocity: a = kp (v_d - v), saturated
    heading_kp_per_s2: float = 30.0       # PD on yaw: alpha = kp (psi_d - psi) - kd omega
    heading_kd_per_s: float = 10.0
    bumper_stiffness_N_per_m: float = 3000.0
    bumper_damping_Ns_per_m: float = 0.0  # extra contact damping [N s/m] (0: purely elastic, ISO Annex A)
    # contact yield of the drive [m/s per N]: the velocity reference gives way to the force people exert on
    # the robot (v_ref = v_d + a F, kernels/control.py); 0 = the drive holds its command against a push
    contact_admittance_mps_per_N: float = 0.0
    # soft start [s]: over the first start_ramp_s of every episode the controller's velocity command is scaled by
    # a factor rising linearly from 0 to 1 (warpcrowd/task.py; any controller); 0 = off
    start_ramp_s: float = 0.0
    # the camera heading follows the commanded motion direction (the yaw action is ignored; kernels/control.py):
    # the robot looks where it drives. False = the paper's three independent actions
    heading_follows_motion: bool = False

    def validate(self):
        _check("robot.radius_m", self.radius_m, 0.1, 1.0)
        _check_bool("robot.heading_follows_motion", self.heading_follows_motion)
        _check("robot.height_m", self.height_m, 0.1, 2.0)
        _check("robot.mass_kg", self.mass_kg, 1.0, 500.0)
        _check("robot.max_speed_mps", self.max_speed_mps, 0.0, 5.0, lo_open=True)
        _check("robot.max_accel_mps2", self.max_accel_mps2, 0.0, 20.0, lo_open=True)
        _check("robot.max_yaw_rate_radps", self.max_yaw_rate_radps, 0.0, 20.0, lo_open=True)
        _check("robot.max_yaw_accel_radps2", self.max_yaw_accel_radps2, 0.0, 100.0, lo_open=True)
        _check("robot.velocity_kp_per_s", self.velocity_kp_per_s, 0.0, 200.0, lo_open=True)
        _check("robot.heading_kp_per_s2", self.heading_kp_per_s2, 0.0, 1e4, lo_open=True)
        _check("robot.heading_kd_per_s", self.heading_kd_per_s, 0.0, 1e3)
        _check("robot.bumper_stiffness_N_per_m", self.bumper_stiffness_N_per_m, 0.0, 1e7, lo_open=True)
        _check("robot.bumper_damping_Ns_per_m", self.bumper_damping_Ns_per_m, 0.0, 1e5)
        _check("robot.contact_admittance_mps_per_N", self.contact_admittance_mps_per_N, 0.0, 1.0)
        _check("robot.start_ramp_s", self.start_ramp_s, 0.0, 60.0)


@dataclass
class CameraConfig(_Validated):
    """Depth camera modelled on an Intel RealSense D435 (87 x 58 deg FOV, 0.28 m min-Z at 848x480, 10 m).

    Mounted at the robot's front rim on a mast, pitched down, turning with the robot body (camera heading).
    With 0.8 m height and 10 deg pitch the lowest ray meets the floor ~0.99 m ahead, so lower legs closer
    than ~0.25 m are out of view, like the paper's robot.
    """

    width_px: int = 64
    height_px: int = 48
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    min_range_m: float = 0.28
    max_range_m: float = 10.0
    mount_height_m: float = 0.80
    mount_forward_m: float = 0.30         # from the robot centre (on the rim by default)
    pitch_down_deg: float = 10.0
    history: int = 4                      # depth frames kept per world (K)
    noise_std_m_per_m2: float = 0.001     # axial noise sigma = c * z^2 (structured-light/stereo model)
    dropout_prob: float = 0.01            # per-pixel invalid probability
    extra_cameras: list[str] = field(default_factory=list)  # "down" (45 deg down-angled), "rear"

    def validate(self):
        _check("camera.width_px", self.width_px, 1, 1024, integer=True)
        _check("camera.height_px", self.height_px, 1, 1024, integer=True)
        _check("camera.hfov_deg", self.hfov_deg, 1.0, 179.0)
        _check("camera.vfov_deg", self.vfov_deg, 1.0, 179.0)
        _check("camera.min_range_m", self.min_range_m, 0.0, 5.0)
        _check("camera.max_range_m", self.max_range_m, self.min_range_m, 100.0, lo_open=True)
        _check("camera.mount_height_m", self.mount_height_m, 0.05, 3.0)
        _check("camera.mount_forward_m", self.mount_forward_m, 0.0, 2.0)
        _check("camera.pitch_down_deg", self.pitch_down_deg, -45.0, 89.0)
        _check("camera.history", self.history, 1, 32, integer=True)
        _check("camera.noise_std_m_per_m2", self.noise_std_m_per_m2, 0.0, 1.0)
        _check("camera.dropout_prob", self.dropout_prob, 0.0, 1.0)
        _check_list("camera.extra_cameras", self.extra_cameras, "camera names ('down', 'rear')")
        for c in self.extra_cameras:
            if not isinstance(c, str) or c not in ("down", "rear"):
                raise ConfigError(f"camera.extra_cameras entry {c!r} is unknown; allowed 'down', 'rear'")


@dataclass
class PhysicsConfig(_Validated):
    """Rates of the paper: control 10 Hz; physics 100 Hz with 4 substeps (400 Hz updates)."""

    control_hz: float = 10.0
    physics_hz: float = 100.0
    substeps: int = 4
    xpbd_iterations: int = 4
    nan_guard: bool = True                # detect non-finite / exploding worlds and reset them
    cuda_graph: bool = True               # capture the physics of a control step as one CUDA graph
    park_kinematic: bool = True           # unused pedestrian slots KINEMATIC with joints off (XPBD skips
                                          # them); False solves them like walkers (for benchmarks/NOTES.md)
    max_body_speed_mps: float = 20.0      # a body faster than this marks its world as exploded

    def validate(self):
        _check("physics.control_hz", self.control_hz, 0.5, 100.0)
        _check("physics.physics_hz", self.physics_hz, self.control_hz, 2000.0)
        ratio = self.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError(f"physics.physics_hz={self.physics_hz} must be an integer multiple of "
                              f"physics.control_hz={self.control_hz}")
        _check("physics.substeps", self.substeps, 1, 64, integer=True)
        _check("physics.xpbd_iterations", self.xpbd_iterations, 1, 64, integer=True)
        _check("physics.max_body_speed_mps", self.max_body_speed_mps, 1.0, 1e3)
        _check_bool("physics.nan_guard", self.nan_guard)
        _check_bool("physics.cuda_graph", self.cuda_graph)
        _check_bool("physics.park_kinematic", self.park_kinematic)
        if not self.nan_guard:
            warnings.warn("physics.nan_guard=false: NaN or exploding physics will not be detected, and the worlds "
                          "it hits will not be reset")

    @property
    def substeps_per_control_step(self) -> int:
        return int(round(self.physics_hz / self.control_hz)) * self.substeps

    @property
    def dt_substep_s(self) -> float:
        return 1.0 / (self.physics_hz * self.substeps)


@dataclass
class ContactConfig(_Validated):
    """Human-robot contact: compliant, after ISO/TS 15066:2016 Annex A (Table A.2 body model)."""

    pain_threshold_N: float = 130.0       # lower leg, quasi-static (the paper's criterion)
    region_thresholds: bool = False       # also report per-region ratios (ISO/TS 15066 Table A.2)

    def validate(self):
        _check("contact.pain_threshold_N", self.pain_threshold_N, 0.0, 1e4, lo_open=True)
        _check_bool("contact.region_thresholds", self.region_thresholds)


@dataclass
class RewardConfig(_Validated):
    """Reward scales (legged_gym style: each term a named function in warpcrowd/rewards.py)."""

    progress: float = 2.0                 # per metre of progress along the path
    behind_furthest: float = -2.0         # per metre behind the furthest path point reached, per step; at
                                          # -progress the two terms are the progress reward every shipped policy
                                          # learned with (0 = off; train/RESULTS.md, "The progress reward fixed")
    path_deviation: float = -0.1          # per metre away from the path, per step
    disturbance: float = -1.0             # per unit of contact_force_ratio (peak force / 130 N), per step
    violation: float = -10.0              # once, when 130 N is exceeded (ends the episode)
    goal: float = 10.0                    # once, on reaching the goal
    time: float = -0.01                   # per step (switch off with 0)
    action_rate: float = -0.01            # smoothness: squared change of normalised actions (0 = off)
    approach: float = 0.0                 # per m/s of the robot's speed into a person within 0.3 m, beyond
                                          # 0.3 m/s, per step (rewards.approach; off by default)
    collision_course: float = 0.0         # per m/s of the closing speed of anyone (walker or robot) who, at the
                                          # present velocities, would touch the robot within 1 s, beyond 0.3 m/s,
                                          # per step (rewards.collision_course; off by default)
    blind_motion: float = 0.0             # per m/s of the robot's speed beyond 0.2 m/s in a direction no camera
                                          # sees, per step (rewards.blind_motion; off by default)

    def validate(self):
        # rewards are >= 0 and penalties <= 0: a flipped sign would train the opposite behaviour silently
        for name in ("progress", "goal"):
            _check(f"reward.{name}", getattr(self, name), 0.0, 1e4)
        for name in ("behind_furthest", "path_deviation", "disturbance", "violation", "time", "action_rate",
                     "approach", "collision_course", "blind_motion"):
            _check(f"reward.{name}", getattr(self, name), -1e4, 0.0)


@dataclass
class ConstraintConfig(_Validated):
    """The violation penalty as a Lagrange multiplier (warpcrowd/constraint.py; off while ``multiplier_lr`` is 0).

    Constrained RL in its plainest form (PPO-Lagrangian with one critic; Altman 1999, Ray et al. 2019): the
    episode's violation probability is kept at or below ``violation_rate``. After every rollout the multiplier
    lambda takes a projected gradient step on the dual, lambda <- clip(lambda + lr * (rate - target), 0, max),
    with ``rate`` the share of the rollout's finished episodes that ended in a violation; the violating step
    then costs ``reward.violation - lambda``. The first step waits one episode length after the env starts (the
    episodes finished before then are the short ones, mostly violations). lambda is saved in every checkpoint and
    restored on ``--resume``."""

    violation_rate: float = 0.05          # target share of episodes ending in a violation (the constraint)
    multiplier_lr: float = 0.0            # reward units per unit of (rate - target), per rollout (0 = off)
    multiplier_max: float = 100.0         # cap on lambda [reward units]: keeps returns and the critic bounded
    normalize_reward: bool = False        # scale each step's reward by 1 / (1 + lambda) (Stooke, Achiam & Abbeel
                                          # 2020): returns keep the unconstrained task's scale as lambda grows

    @property
    def enabled(self) -> bool:
        return self.multiplier_lr > 0.0

    def validate(self):
        _check_bool("constraint.normalize_reward", self.normalize_reward)
        _check("constraint.violation_rate", self.violation_rate, 0.0, 1.0)
        _check("constraint.multiplier_lr", self.multiplier_lr, 0.0, 1e3)
        _check("constraint.multiplier_max", self.multiplier_max, 0.0, 1e4)


SHIELD_MODES = ("scale", "slide")


@dataclass
class ShieldConfig(_Validated):
    """Speed and separation monitoring on the robot's own depth cameras (warpcrowd/shield.py; off by default,
    the paper has none): a safety layer between any controller and the drive.

    Every control step the commanded velocity is scaled down (direction kept) until its speed toward every
    obstacle point of the depth history is at most sqrt(v_c^2 + 2 a (s - s_0)^+) at separation s (ISO/TS 15066
    speed and separation monitoring with a power-and-force-limited contact speed v_c), and to ``blind_speed_mps``
    when the commanded direction is outside every camera's horizontal field of view. With ``mode="slide"`` the
    excess speed toward the worst points is first taken out of the command (its motion along them is kept, the
    robot slides past instead of braking), and only what still breaks a limit is scaled."""

    enabled: bool = False
    mode: str = "scale"                   # "scale": the whole command shrinks; "slide": the closing part first
    contact_speed_mps: float = 0.45       # v_c: ISO/TS 15066 Annex A transient contact speed F / sqrt(mu k):
                                          # 130 N / sqrt(26 kg x 2857 N/m) = 0.48 m/s (whole-body reduced mass)
    blind_speed_mps: float = 0.45         # top speed in a direction no camera sees
    braking_accel_mps2: float = 1.5       # a: deceleration assumed when braking (robot.max_accel_mps2's default)
    person_speed_mps: float = 1.0         # v_h: a person's assumed speed toward the robot; s_0 = v_h (age + T)
    min_height_m: float = 0.05            # depth points between these heights are obstacles (floor excluded)
    max_height_m: float = 1.9
    pixel_stride: int = 2                 # every n-th row and column of each frame

    def validate(self):
        _check_bool("shield.enabled", self.enabled)
        if self.mode not in SHIELD_MODES:
            raise ConfigError(f"shield.mode={self.mode!r} is unknown; allowed {list(SHIELD_MODES)}")
        _check("shield.contact_speed_mps", self.contact_speed_mps, 0.0, 5.0)
        _check("shield.blind_speed_mps", self.blind_speed_mps, 0.0, 5.0)
        _check("shield.braking_accel_mps2", self.braking_accel_mps2, 0.0, 50.0, lo_open=True)
        _check("shield.person_speed_mps", self.person_speed_mps, 0.0, 5.0)
        _check("shield.min_height_m", self.min_height_m, 0.0, 3.0)
        _check("shield.max_height_m", self.max_height_m, 0.0, 3.0)
        if self.max_height_m <= self.min_height_m:
            raise ConfigError(f"shield.max_height_m={self.max_height_m} must be above shield.min_height_m="
                              f"{self.min_height_m}")
        _check("shield.pixel_stride", self.pixel_stride, 1, 64, integer=True)


@dataclass
class RandomizationConfig(_Validated):
    """Domain randomisation, drawn per world at every reset (all off by default; the paper has none).

    The ``*_scale`` fields are (low, high) ranges of a factor drawn from U(low, high) per world."""

    robot_mass_scale: tuple[float, float] = (1.0, 1.0)   # robot body mass and inertia x U(lo, hi); the drive
                                                         # keeps assuming the nominal mass (a model mismatch)
    traction_scale: tuple[float, float] = (1.0, 1.0)     # the drive's grip: robot.max_accel_mps2, max_yaw_accel_radps2
                                                         # x U(lo, hi): motor authority, and on a slippery floor
                                                         # the wheels' grip (an omni base cannot push harder
                                                         # than mu m g)
    depth_noise_scale: tuple[float, float] = (1.0, 1.0)  # camera.noise_std_m_per_m2 and camera.dropout_prob
                                                         # x U(lo, hi) (the dropout capped at 1)
    action_latency_prob: float = 0.0                     # share of episodes whose actions act one control
                                                         # step (0.1 s) late

    # allowed range of each scale factor's bounds
    SCALE_LIMITS: ClassVar[dict[str, tuple[float, float]]] = {
        "robot_mass_scale": (0.25, 4.0), "traction_scale": (0.1, 4.0), "depth_noise_scale": (0.0, 10.0)}

    @property
    def enabled(self) -> bool:
        return (any(tuple(getattr(self, name)) != (1.0, 1.0) for name in self.SCALE_LIMITS)
                or self.action_latency_prob > 0.0)

    def validate(self):
        for name, (lo, hi) in self.SCALE_LIMITS.items():
            _check_range_pair(f"randomization.{name}", getattr(self, name), lo, hi)
        _check("randomization.action_latency_prob", self.action_latency_prob, 0.0, 1.0)


@dataclass
class TaskConfig(_Validated):
    goal_distance_m: float = 5.0          # goal placed this far ahead along the hallway (paper)
    goal_radius_m: float = 0.5
    episode_length_s: float = 30.0        # time limit (paper's slowest bin: 16.3 s mean, sigma 6.9)
    num_waypoints: int = 5                # next waypoints in the robot frame
    waypoint_spacing_m: float = 0.5
    human_label_cap_m: float = 10.0       # aux target when no human is in view
    wall_label_cap_m: float = 5.0
    episodes_per_layout: int = 32         # cached start/goal/A* paths per hallway
    # the path the robot is given (waypoints, goal, progress, and the baselines' pursuit) runs this far [m] to the
    # side of the A* path its crowd keeps to, right in right-hand traffic (planner.PathGeometry); 0 = the A* path
    lane_offset_m: float = 0.0
    # the path-deviation cost counts the distance [m] from that path beyond this (rewards.path_deviation): detours
    # around people within it are free. Below lane_offset_m it is what asks the robot to keep to the moved path
    path_tolerance_m: float = 0.5
    density_levels_ppm2: list[float] = field(default_factory=list)  # eval grid (set by eval)

    def validate(self):
        _check("task.goal_distance_m", self.goal_distance_m, 0.5, 50.0)
        _check("task.goal_radius_m", self.goal_radius_m, 0.05, 5.0)
        _check("task.episode_length_s", self.episode_length_s, 1.0, 3600.0)
        _check("task.num_waypoints", self.num_waypoints, 1, 64, integer=True)
        _check("task.waypoint_spacing_m", self.waypoint_spacing_m, 0.05, 5.0)
        _check("task.human_label_cap_m", self.human_label_cap_m, 0.1, 100.0)
        _check("task.wall_label_cap_m", self.wall_label_cap_m, 0.1, 100.0)
        _check("task.episodes_per_layout", self.episodes_per_layout, 1, 4096, integer=True)
        # obstacles keep 0.6 m from every route (scenes_usd/generate.py): beyond 0.6 m the path would run into them
        _check("task.lane_offset_m", self.lane_offset_m, 0.0, 0.6)
        _check("task.path_tolerance_m", self.path_tolerance_m, 0.0, 5.0)
        _check_list("task.density_levels_ppm2", self.density_levels_ppm2, "densities [persons/m^2]")
        for k, level in enumerate(self.density_levels_ppm2):
            _check(f"task.density_levels_ppm2[{k}]", level, 0.0, 4.0)


@dataclass
class TrainConfig(_Validated):
    max_steps: int = 5_000_000            # control steps over all worlds (paper: 5M)
    num_steps_per_env: int = 24
    learning_rate: float = 3e-4
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    entropy_coef: float = 0.005
    # PPO's adaptive step size (rsl-rl's "adaptive" schedule): after every mini-batch the learning rate is divided
    # by 1.5 when the mean KL divergence from the rollout's policy exceeds 2x this, and multiplied by 1.5 below half
    # of it (bounded to [1e-5, 1e-2]). So it caps how far one iteration moves the policy; at the paper's 5M steps
    # on 4,096 worlds a run has only ~51 iterations (train/RESULTS.md, "PPO's step size").
    desired_kl: float = 0.01
    aux_loss_coef: float = 1.0
    gamma: float = 0.99
    lam: float = 0.95
    save_interval: int = 50
    mixed_precision: bool = False
    # The actor also reads the critic's privileged group (the nearest people's positions and velocities in the
    # robot frame, all around): a teacher / upper bound on what better sensing could give, not deployable.
    # Train it on the densities it will meet: empty slots read as a person at (10, 10) m standing still, and a
    # teacher trained at 1.0 p/m^2 alone never moved in an empty hallway (train/RESULTS.md, "Is sensing the limit
    # of the best recipe?").
    privileged_actor: bool = False
    # An asymmetric critic that also knows which of the nearest people ignore the robot (the ``attention`` group):
    # the hidden cause of most failures ("What limits the shipped policy"), given to the value function only, so
    # it can price an encounter before its outcome. The actor, and so the deployed policy, never reads it.
    critic_sees_attention: bool = False
    # The privileged actor also reads the ``attention`` group: which of the nearest people (the privileged group's
    # slots, in its order) ignore the robot. An upper bound on a sensor that tells them apart before contact (gaze
    # or head pose from a colour camera); not deployable. Needs ``privileged_actor`` (the flags are per slot).
    actor_sees_attention: bool = False
    # Learning from a planner on the policy's own states (DAgger's labels, Ross et al. 2011, kept inside PPO as an
    # extra loss, as in DAPG, Rajeswaran et al. 2018): every step the environment also computes what the privileged
    # dwa planner (warpcrowd.baselines, clearance ``imitation_margin_m``) would command in each world's state (the
    # ``expert_actions`` group; not an input of any network), and every PPO mini-batch adds ``imitation_coef`` x the
    # mean squared difference between the actor's mean action and it. The weight falls linearly to 0 over the first
    # ``imitation_iterations`` PPO iterations (0: it stays). dwa, because at a 0.2 m clearance it is the strongest
    # controller measured here above 1.0 p/m^2 (train/RESULTS.md, "Told who ignores the robot"); the student sees only
    # its own sensors, so this asks how much of the planner's behaviour a depth policy can take over.
    imitation_coef: float = 0.0
    imitation_iterations: int = 0
    imitation_margin_m: float = 0.2
    # Mirror symmetry (warpcrowd.mirror through rsl-rl's Symmetry extension; Mittal et al., ICRA 2024): every
    # mini-batch also holds its mirror image (the same transitions reflected: a crowd that keeps to the other
    # side), and / or a loss on the actor's disagreement with its own mirror image, weighted by mirror_loss_coef
    mirror_augmentation: bool = False
    mirror_loss_coef: float = 0.0
    # The network's size (actor and critic alike; warpcrowd.policy): the MLP's hidden layers after the fusion, and the
    # width of the linear bottleneck after the CNN (0 = none: the CNN's 768 flattened features go to the MLP).
    # The defaults are the paper's shallow MLP; checkpoints keep their own (infos["runner_cfg"]).
    hidden_dims: tuple[int, ...] = (128, 64)
    feature_dim: int = 64

    def validate(self):
        _check("train.max_steps", self.max_steps, 1, 10**12, integer=True)
        _check("train.num_steps_per_env", self.num_steps_per_env, 1, 4096, integer=True)
        _check("train.learning_rate", self.learning_rate, 0.0, 1.0, lo_open=True)
        _check("train.num_learning_epochs", self.num_learning_epochs, 1, 100, integer=True)
        _check("train.num_mini_batches", self.num_mini_batches, 1, 4096, integer=True)
        _check("train.entropy_coef", self.entropy_coef, 0.0, 1.0)
        _check("train.desired_kl", self.desired_kl, 0.0, 1.0, lo_open=True)
        _check("train.aux_loss_coef", self.aux_loss_coef, 0.0, 100.0)
        _check("train.gamma", self.gamma, 0.0, 1.0)
        _check("train.lam", self.lam, 0.0, 1.0)
        _check("train.save_interval", self.save_interval, 1, 10**6, integer=True)
        _check_bool("train.mixed_precision", self.mixed_precision)
        _check_bool("train.privileged_actor", self.privileged_actor)
        _check_bool("train.critic_sees_attention", self.critic_sees_attention)
        _check_bool("train.actor_sees_attention", self.actor_sees_attention)
        if self.actor_sees_attention and not self.privileged_actor:
            raise ConfigError("train.actor_sees_attention=true needs train.privileged_actor=true: the attention flags "
                              "name the privileged group's nearest-people slots and mean nothing without them")
        _check("train.imitation_coef", self.imitation_coef, 0.0, 100.0)
        _check("train.imitation_iterations", self.imitation_iterations, 0, 10**6, integer=True)
        _check("train.imitation_margin_m", self.imitation_margin_m, 0.01, 5.0)
        _check_bool("train.mirror_augmentation", self.mirror_augmentation)
        _check("train.mirror_loss_coef", self.mirror_loss_coef, 0.0, 100.0)
        if not (isinstance(self.hidden_dims, (tuple, list)) and 1 <= len(self.hidden_dims) <= 8):
            raise ConfigError(f"train.hidden_dims={self.hidden_dims!r} must be a list of 1 to 8 layer widths")
        for k, width in enumerate(self.hidden_dims):
            _check(f"train.hidden_dims[{k}]", width, 1, 4096, integer=True)
        _check("train.feature_dim", self.feature_dim, 0, 4096, integer=True)


@dataclass
class WarpCrowdConfig(_Validated):
    """The whole task tree. ``num_envs`` worlds on ``device`` ("cuda", "cuda:0", "cpu" or None = best)."""

    num_envs: int = 200
    device: str | None = None
    seed: int = 0
    scene: SceneConfig = field(default_factory=SceneConfig)
    pedestrian: PedestrianBodyConfig = field(default_factory=PedestrianBodyConfig)
    crowd: CrowdConfig = field(default_factory=CrowdConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    constraint: ConstraintConfig = field(default_factory=ConstraintConfig)
    shield: ShieldConfig = field(default_factory=ShieldConfig)

    def validate(self):
        for name, sub in _SUBCONFIGS.items():
            if not isinstance(getattr(self, name), sub):
                raise ConfigError(not_a_section_message(name, getattr(self, name)))
        _check("num_envs", self.num_envs, 1, 1 << 20, integer=True)
        _check("seed", self.seed, 0, 2**31 - 1, integer=True)
        if self.device is not None:
            from warpcrowd.device import check_device_name
            check_device_name(self.device)
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, _Validated):
                v.validate()

    @classmethod
    def from_dict(cls, d: dict) -> "WarpCrowdConfig":
        """Build from a nested dict (e.g. a checkpoint's stored config); unknown keys are errors."""
        kwargs = {}
        hints = {f.name: f for f in dataclasses.fields(cls)}
        for k, v in d.items():
            if k not in hints:
                raise ConfigError(f"unknown config key {k!r}; allowed {sorted(hints)}")
            sub = _SUBCONFIGS.get(k)
            if sub is not None:
                if not isinstance(v, dict):
                    raise ConfigError(f"config key {k!r} must be a mapping, got {type(v).__name__}")
                fields = {f.name: f for f in dataclasses.fields(sub)}
                unknown = set(v) - set(fields)
                if unknown:
                    raise ConfigError(f"unknown keys {sorted(unknown)} in {k!r}; allowed {sorted(fields)}")
                kwargs[k] = sub(**{n: json_value(fields[n], x) for n, x in v.items()})
            else:
                kwargs[k] = v
        return cls(**kwargs)


_SUBCONFIGS = {"scene": SceneConfig, "pedestrian": PedestrianBodyConfig, "crowd": CrowdConfig,
               "robot": RobotConfig, "camera": CameraConfig, "physics": PhysicsConfig,
               "contact": ContactConfig, "reward": RewardConfig, "task": TaskConfig, "train": TrainConfig,
               "randomization": RandomizationConfig, "constraint": ConstraintConfig,
               "shield": ShieldConfig}


def not_a_section_message(name: str, value: Any, section: type | None = None) -> str:
    """The error for a whole config section (``crowd``, of class ``section``; default: the top-level section of
    that name) given a value (``--set crowd=5``): set its fields."""
    f = dataclasses.fields(section or _SUBCONFIGS[name])[0]
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    return (f"{name} is a config section, not a value (got {_short(value)}); set its fields, e.g. "
            f"{name}.{f.name}={json.dumps(default)}")
