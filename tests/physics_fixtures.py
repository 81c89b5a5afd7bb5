"""Hand-made hallways, episode tables and small helpers for the physics and crowd tests (CPU).

Layouts are ``scenes_usd.layout.HallwayLayout`` objects built here from a few numbers (no generator, no
USD), so the tests know every wall exactly: a straight corridor along x, centred at the origin, with clear
width ``width_m`` (|y| < width / 2) and length ``length_m`` (|x| < length / 2), closed by four wall boxes.

The helpers write poses straight into the world's device arrays (tests only: the library never does this
on the host) so a test can put a robot and pedestrians exactly where it needs them after a reset.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import newton
import numpy as np
import warp as wp

from kernels.crowd import FLAG_INATTENTIVE, FLAG_STANDING
from scenes_usd.layout import HallwayLayout
from warpcrowd.config import (CrowdConfig, PedestrianBodyConfig, PhysicsConfig, RobotConfig, SceneConfig,
                              WarpCrowdConfig)
from warpcrowd.calibrate import weidmann_speed_mps  # noqa: F401  (tests and benchmarks use F.weidmann_speed_mps)
from warpcrowd.world import CrowdWorld

DEV = "cpu"
WALL_THICKNESS_M = 0.2
WALL_HEIGHT_M = 2.5


def corridor_layout(width_m: float, length_m: float, resolution_m: float = 0.1,
                    name: str | None = None) -> HallwayLayout:
    """Straight corridor along x: free for |x| < length/2, |y| < width/2; four walls of 0.2 m around it."""
    t, hw, hl = WALL_THICKNESS_M, width_m / 2, length_m / 2
    boxes = np.array([[0.0, hw + t / 2, hl + t, t / 2, 0.0, WALL_HEIGHT_M],
                      [0.0, -hw - t / 2, hl + t, t / 2, 0.0, WALL_HEIGHT_M],
                      [hl + t / 2, 0.0, t / 2, hw, 0.0, WALL_HEIGHT_M],
                      [-hl - t / 2, 0.0, t / 2, hw, 0.0, WALL_HEIGHT_M]], np.float32)
    origin = np.array([-hl - t, -hw - t], np.float64)
    H = int(round((width_m + 2 * t) / resolution_m))
    W = int(round((length_m + 2 * t) / resolution_m))
    ys = origin[1] + (np.arange(H) + 0.5) * resolution_m
    xs = origin[0] + (np.arange(W) + 0.5) * resolution_m
    free = (np.abs(ys)[:, None] < hw) & (np.abs(xs)[None, :] < hl)
    occ = np.where(free, 0, 1).astype(np.uint8)
    route = np.array([[-hl + 0.5, 0.0], [hl - 0.5, 0.0]], np.float32)
    streams = np.array([[[-hl + 0.3, 0.0], [hl - 0.3, 0.0]]], np.float32)
    lay = HallwayLayout(name=name or f"corridor_{width_m:.1f}x{length_m:.1f}", kind="straight", boxes=boxes,
                        box_kinds=["wall"] * 4, occupancy=occ, grid_origin_xy=origin, routes=[route],
                        stream_axes=streams, corridor_widths_m=np.array([width_m], np.float32),
                        free_area_m2=float(free.sum()) * resolution_m**2, resolution_m=resolution_m)
    lay.validate()
    return lay


def straight_episodes(num_layouts: int, start_xy=(-3.0, 0.0), goal_xy=(3.0, 0.0), start_yaw: float = 0.0,
                      num_episodes: int = 2, path_points: int = 11, max_path_points: int = 32):
    """Episode table (same start, goal and straight path in every layout), as the world expects it."""
    L, E, P = num_layouts, num_episodes, max_path_points
    path = np.linspace(start_xy, goal_xy, path_points).astype(np.float32)
    padded = np.repeat(path[-1:], P, axis=0)
    padded[:path_points] = path
    length = float(np.linalg.norm(np.subtract(goal_xy, start_xy)))
    return SimpleNamespace(
        start_xy=np.tile(np.asarray(start_xy, np.float32), (L, E, 1)),
        start_yaw=np.full((L, E), start_yaw, np.float32),
        goal_xy=np.tile(np.asarray(goal_xy, np.float32), (L, E, 1)),
        path_xy=np.tile(padded, (L, E, 1, 1)),
        path_len=np.full((L, E), path_points, np.int32),
        path_length_m=np.full((L, E), length, np.float32))


def make_config(num_envs: int = 1, *, crowd: dict | None = None, robot: dict | None = None,
                pedestrian: dict | None = None, physics: dict | None = None, max_boxes: int = 4,
                seed: int = 0) -> WarpCrowdConfig:
    return WarpCrowdConfig(num_envs=num_envs, device=DEV, seed=seed, scene=SceneConfig(max_boxes=max_boxes),
                           crowd=CrowdConfig(**(crowd or {})), robot=RobotConfig(**(robot or {})),
                           pedestrian=PedestrianBodyConfig(**(pedestrian or {})),
                           physics=PhysicsConfig(**(physics or {})))


def make_world(cfg: WarpCrowdConfig, layouts, episodes=None, forced_layouts=None) -> CrowdWorld:
    """A CrowdWorld on the CPU; world w uses layout ``forced_layouts[w]`` (default: w mod L), episode 0."""
    episodes = episodes if episodes is not None else straight_episodes(len(layouts))
    world = CrowdWorld(cfg, layouts, episodes, DEV)
    N = cfg.num_envs
    lay = np.arange(N) % len(layouts) if forced_layouts is None else np.asarray(forced_layouts)
    world.forced_layout.assign(lay.astype(np.int32))
    world.forced_episode.assign(np.zeros(N, np.int32))
    return world


# ---------------------------------------------------------------------------------------------- poses
def quat_yaw_np(yaw: float) -> np.ndarray:
    """Warp quaternion (x, y, z, w) of a rotation by ``yaw`` about +z."""
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)], np.float32)


def quat_rotate_np(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4) in (x, y, z, w) order."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _set_rows(arr: wp.array, rows: dict):
    a = arr.numpy()
    for i, v in rows.items():
        a[i] = v
    arr.assign(a)


def _sync_states(world: CrowdWorld):
    wp.copy(world.state_1.body_q, world.state_0.body_q)
    wp.copy(world.state_1.body_qd, world.state_0.body_qd)


def place_robot(world: CrowdWorld, w: int, xy, yaw: float = 0.0, vel_xy=(0.0, 0.0)):
    """Put world w's robot at ``xy`` (z = half its height) with yaw and planar velocity [m/s]."""
    rb = int(world.robot_body.numpy()[w])
    z = world.cfg.robot.height_m / 2
    _set_rows(world.state_0.body_q, {rb: np.r_[xy[0], xy[1], z, quat_yaw_np(yaw)]})
    _set_rows(world.state_0.body_qd, {rb: np.r_[vel_xy[0], vel_xy[1], 0.0, 0.0, 0.0, 0.0]})
    _sync_states(world)


def place_pedestrian(world: CrowdWorld, w: int, p: int, xy, yaw: float = 0.0, goal_xy=None,
                     standing: bool = True, inattentive: bool = False, desired_speed: float | None = None,
                     direction: int | None = None):
    """Put pedestrian slot p of world w upright at ``xy`` facing ``yaw``, at rest.

    Standing: its anchor (goal) is ``goal_xy`` (default: where it stands). Walking: it heads for
    ``goal_xy``; ``direction`` (+1 / -1) tells ``update_goals`` which end of its stream it walks to next.
    """
    pc = world.cfg.pedestrian
    tb = int(world.ped_first_body.numpy()[w, p])
    jr = int(world.ped_root_joint.numpy()[w, p])
    q = quat_yaw_np(yaw)
    hip = np.array([xy[0], xy[1], pc.hip_height_m], np.float32)
    rows = {tb: np.r_[hip, q]}
    for k, side in enumerate((-1.0, 1.0)):
        off = quat_rotate_np(q, np.array([0.0, pc.hip_offset_m * side, 0.0], np.float32))
        rows[tb + 1 + k] = np.r_[hip + off, q]
    _set_rows(world.state_0.body_q, rows)
    _set_rows(world.state_0.body_qd, {b: np.zeros(6, np.float32) for b in rows})
    _set_rows(world.model.joint_X_p, {jr: np.r_[0.0, 0.0, pc.hip_height_m, 0.0, 0.0, 0.0, 1.0]})
    _set_solver_active(world, tb, jr, True)
    flags = (int(FLAG_STANDING) if standing else 0) | (int(FLAG_INATTENTIVE) if inattentive else 0)
    _set_rows(world.ped_flags, {(w, p): flags})
    _set_rows(world.ped_active, {(w, p): 1})
    _set_rows(world.ped_goal, {(w, p): np.asarray(goal_xy if goal_xy is not None else xy, np.float32)})
    if desired_speed is not None:
        _set_rows(world.ped_desired_speed, {(w, p): desired_speed})
    if direction is not None:
        _set_rows(world.ped_direction, {(w, p): direction})
    _sync_states(world)


def _set_solver_active(world: CrowdWorld, tb: int, jr: int, active: bool):
    """As kernels.resets does: a parked slot's 3 bodies are KINEMATIC and its 3 joints disabled."""
    flag = int(newton.BodyFlags.DYNAMIC if active else newton.BodyFlags.KINEMATIC)
    _set_rows(world.model.body_flags, {tb + k: flag for k in range(3)})
    _set_rows(world.model.joint_enabled, {jr + k: active for k in range(3)})
    world.solver.notify_model_changed(newton.ModelFlags.BODY_PROPERTIES)


def park_pedestrian(world: CrowdWorld, w: int, p: int):
    """Deactivate slot p of world w and move its bodies (and its root anchor) 50 m below the floor."""
    tb = int(world.ped_first_body.numpy()[w, p])
    jr = int(world.ped_root_joint.numpy()[w, p])
    park = np.r_[100.0 + 2.0 * p, 0.0, -50.0, 0.0, 0.0, 0.0, 1.0].astype(np.float32)
    _set_rows(world.state_0.body_q, {tb + k: park for k in range(3)})
    _set_rows(world.state_0.body_qd, {tb + k: np.zeros(6, np.float32) for k in range(3)})
    _set_rows(world.model.joint_X_p, {jr: np.r_[0.0, 0.0, -50.0, 0.0, 0.0, 0.0, 1.0]})
    _set_solver_active(world, tb, jr, False)
    _set_rows(world.ped_active, {(w, p): 0})
    _sync_states(world)


def actions_for_speed(world: CrowdWorld, speed_mps, heading_rel=0.0) -> wp.array:
    """(N, 3) actions that command ``speed_mps`` (scalar or per world) at ``heading_rel`` (fraction of pi)."""
    N = world.num_worlds
    v = np.broadcast_to(np.asarray(speed_mps, np.float32), (N,))
    a = np.zeros((N, 3), np.float32)
    a[:, 0] = 2.0 * v / world.cfg.robot.max_speed_mps - 1.0
    a[:, 1] = heading_rel
    return wp.array(a, dtype=float, device=world.device)


# ---------------------------------------------------------------------------------------------- readouts
def body_arrays(world: CrowdWorld):
    """Copies of the current body poses (N_bodies, 7) and velocities (N_bodies, 6) (on the CPU, numpy() is a
    view of memory that later substeps overwrite)."""
    return world.state_0.body_q.numpy().copy(), world.state_0.body_qd.numpy().copy()


def tilt_deg(q: np.ndarray) -> np.ndarray:
    """Angle [deg] between each body's z axis and the world's z axis; ``q`` (..., 7) transforms."""
    z = quat_rotate_np(q[..., 3:7], np.broadcast_to(np.array([0.0, 0.0, 1.0], np.float32), q[..., :3].shape))
    return np.degrees(np.arccos(np.clip(z[..., 2], -1.0, 1.0)))


def active_torsos(world: CrowdWorld) -> tuple[np.ndarray, np.ndarray]:
    """(world index, torso body index) of every active pedestrian."""
    act = world.ped_active.numpy().astype(bool)
    wi, _ = np.nonzero(act)
    return wi, world.ped_first_body.numpy()[act]


def capsule_segments(world: CrowdWorld, q: np.ndarray, torso_body: int):
    """Axis end points (3, 2, 3) and radii (3,) of the torso and two leg capsules of one pedestrian."""
    g = world.geom
    hh = np.array([g.torso_half_height, g.leg_half_height, g.leg_half_height])
    oz = np.array([g.torso_offset_z, g.leg_offset_z, g.leg_offset_z])
    rad = np.array([g.torso_radius, g.leg_radius, g.leg_radius])
    seg = np.zeros((3, 2, 3))
    for part in range(3):
        X = q[torso_body + part]
        rot = X[3:7]
        ctr = X[:3] + quat_rotate_np(rot, np.array([0.0, 0.0, oz[part]]))
        ax = quat_rotate_np(rot, np.array([0.0, 0.0, 1.0]))
        seg[part] = (ctr - ax * hh[part], ctr + ax * hh[part])
    return seg, rad


def segment_distance(p1, q1, p2, q2, samples: int = 65) -> float:
    """Distance between two 3-D segments by dense sampling of one and exact projection onto the other."""
    s = np.linspace(0.0, 1.0, samples)[:, None]
    pts = p1 + (q1 - p1) * s
    d = q2 - p2
    L2 = max(float(d @ d), 1e-12)
    t = np.clip(((pts - p2) @ d) / L2, 0.0, 1.0)[:, None]
    return float(np.min(np.linalg.norm(pts - (p2 + d * t), axis=1)))


# ---------------------------------------------------------------------------------------------- crowd flow
def measure_fundamental_diagram(densities, width_m: float = 4.0, length_m: float = 12.0, warmup_s: float = 3.0,
                                measure_s: float = 5.0, window_half_length_m: float = 3.0,
                                ordered_lanes: bool = True, seed: int = 0, crowd: dict | None = None,
                                progress=None) -> dict:
    """Mean walking speed against density in a straight corridor, one world per density, one model.

    Walkers only (standing_fraction 0), two opposing streams that keep right and turn round near the ends
    (kernels.crowd.update_goals); the robot is parked outside the corridor (6 m from it, beyond every
    interaction range). With ``ordered_lanes`` the walkers start in their lanes, those on the right half
    (y < 0) walking +x and the others -x (the ordered bidirectional flow of Zhang et al. 2012, J. Stat.
    Mech. P02002); otherwise with the reset's random directions. All start at their desired speed. Speed and density are measured in the middle of the corridor (|x| < window half
    length, away from the turning zones), sampled once per control step after the warm-up.

    Returns nominal density, measured local density [p/m^2], mean speed [m/s], Weidmann's speed at the
    local density, and the number of people per world.
    """
    dens = [float(d) for d in densities]
    lay = corridor_layout(width_m, length_m)
    P = int(math.ceil(max(dens) * lay.free_area_m2)) + 1
    c = dict(max_pedestrians=P, standing_fraction=0.0, bidirectional=True, robot_repulsion_strength_N=0.0)
    c.update(crowd or {})
    cfg = make_config(len(dens), crowd=c, seed=seed)
    ep = straight_episodes(1, start_xy=(0.0, width_m / 2 + 6.0), goal_xy=(1.0, width_m / 2 + 6.0))
    world = make_world(cfg, [lay], ep, forced_layouts=[0] * len(dens))
    for i, d in enumerate(dens):
        world.set_density(d, worlds=np.array([i]))
    world.reset_all()
    pf = world.ped_first_body.numpy()
    act_mask = world.ped_active.numpy().astype(bool)
    q, qd = body_arrays(world)
    goal, v0 = world.ped_goal.numpy(), world.ped_desired_speed.numpy()
    direction = world.ped_direction.numpy()
    end = float(lay.stream_axes[0, 1, 0])
    for i in range(len(dens)):
        for p in np.nonzero(act_mask[i])[0]:
            b = pf[i, p]
            if ordered_lanes:
                direction[i, p] = 1 if q[b, 1] < 0.0 else -1
                goal[i, p] = (end * direction[i, p], q[b, 1])
            e = goal[i, p] - q[b, :2]
            e /= max(np.linalg.norm(e), 1e-6)
            qd[b:b + 3, :2] = e * v0[i, p]
            qd[b:b + 3, 2:] = 0.0
    world.ped_direction.assign(direction)
    world.ped_goal.assign(goal)
    world.state_0.body_qd.assign(qd)
    wp.copy(world.state_1.body_qd, world.state_0.body_qd)
    act = actions_for_speed(world, 0.0)
    ctrl_dt = 1.0 / world.cfg.physics.control_hz
    n_warm, n_meas = int(round(warmup_s / ctrl_dt)), int(round(measure_s / ctrl_dt))
    speed_sum = np.zeros(len(dens))
    count = np.zeros(len(dens))
    for k in range(n_warm + n_meas):
        world.step(act)
        if progress is not None:
            progress(k + 1, n_warm + n_meas)
        if k < n_warm:
            continue
        q, qd = body_arrays(world)
        for i in range(len(dens)):
            b = pf[i][act_mask[i]]
            inside = np.abs(q[b, 0]) < window_half_length_m
            speed_sum[i] += np.linalg.norm(qd[b[inside], :2], axis=1).sum()
            count[i] += inside.sum()
    local = count / n_meas / (width_m * 2 * window_half_length_m)
    speed = speed_sum / np.maximum(count, 1)
    return dict(nominal_ppm2=np.array(dens), local_ppm2=local, speed_mps=speed,
                weidmann_mps=weidmann_speed_mps(np.maximum(local, 1e-3)),
                num_peds=world.world_num_peds.numpy().copy(), blowups=int(world.blowup_count.numpy()[0]))


def forge_violations(env, worlds, peak_N: float = 500.0) -> None:
    """From now on every ``env.world.simulate()`` ends with the contact reduction reading ``peak_N`` in the given
    worlds (a slice or index list), as the kernels would after a violating step: tests of what the task does
    with a violation (termination, rewards, logs, the constraint) without staging a collision."""
    peak = wp.to_torch(env.world.peak_force_N)
    orig = env.world.simulate

    def simulate_with_violation():
        orig()
        peak[worlds] = peak_N
    env.world.simulate = simulate_with_violation
