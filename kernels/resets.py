"""Masked per-world resets: new hallway, robot start/goal, crowd at a drawn density; and the NaN guard.

One thread per world (only worlds whose mask is set do work), so a reset never leaves the device and
never rebuilds the model: static box slots are rewritten in ``Model.shape_transform`` / ``shape_scale``,
unused pedestrian slots are parked 50 m below the floor (their root joint's anchor is moved there) and
switched off for the solver (bodies KINEMATIC, their three joints disabled: XPBD then skips them instead of
integrating and solving bodies that nothing touches), and active ones are placed on a jittered hexagonal lattice of free cells (0.45 m spacing, i.e. up to
5.7 persons/m^2 geometrically) drawn without replacement, away from the robot's start and goal.
"""

import newton
import warp as wp

from kernels.crowd import FLAG_INATTENTIVE, FLAG_STANDING, stream_goal
from kernels.geometry import segment_param_2d

PARK_DEPTH_M = wp.constant(-50.0)
BODY_DYNAMIC = wp.constant(int(newton.BodyFlags.DYNAMIC))
BODY_KINEMATIC = wp.constant(int(newton.BodyFlags.KINEMATIC))


@wp.func
def quat_yaw(yaw: float):
    return wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)


@wp.func
def world_rng_key(w: int, reset_count: int, forced_key: int):
    """RNG key of world w's reset number ``reset_count``; evaluation pins it (``forced_key`` >= 0) so a trial's
    draw does not depend on the slot it runs in."""
    if forced_key >= 0:
        return forced_key
    return w * 1000003 + reset_count * 7919


@wp.func
def seg_dist(p: wp.vec2, a: wp.vec2, b: wp.vec2):
    return wp.length(p - (a + (b - a) * segment_param_2d(p, a, b)))


@wp.kernel
def reset_worlds(
    reset_mask: wp.array(dtype=wp.int32),
    seed: int,
    reset_count: wp.array(dtype=wp.int32),           # per world, bumps the RNG stream at each reset
    forced_layout: wp.array(dtype=wp.int32),         # -1: draw; else this layout id
    forced_episode: wp.array(dtype=wp.int32),        # -1: draw; else this episode id
    forced_rng_key: wp.array(dtype=wp.int32),        # -1: per-world stream; else the trial's own key
    density_lo: wp.array(dtype=float),
    density_hi: wp.array(dtype=float),
    # layout bank
    layout_box_pose: wp.array2d(dtype=wp.vec3),      # (L, B)
    layout_box_half: wp.array2d(dtype=wp.vec3),      # (L, B)
    layout_free_area: wp.array(dtype=float),         # (L,)
    layout_candidates: wp.array2d(dtype=wp.vec2),    # (L, C) spawn lattice
    layout_num_candidates: wp.array(dtype=wp.int32),
    layout_streams: wp.array2d(dtype=wp.vec4),       # (L, S)
    layout_num_streams: wp.array(dtype=wp.int32),
    episode_start: wp.array2d(dtype=wp.vec3),        # (L, E) x, y, yaw
    episode_goal: wp.array2d(dtype=wp.vec2),         # (L, E)
    num_episodes: int,
    # model indices
    robot_body: wp.array(dtype=wp.int32),
    robot_z: float,
    ped_first_body: wp.array2d(dtype=wp.int32),
    ped_root_joint: wp.array2d(dtype=wp.int32),
    box_shape: wp.array2d(dtype=wp.int32),           # (N, B) shape index of each box slot
    hip_height: float,
    hip_offset: float,
    clear_radius: float,
    standing_fraction: float,
    inattentive_lo: float,                           # the episode's share of walkers who ignore the robot is drawn
    inattentive_hi: float,                           # uniformly from [lo, hi] (crowd.inattentive_fraction_range)
    speed_mean: float,
    speed_std: float,
    speed_min: float,
    speed_max: float,
    bidirectional: int,
    left_traffic_prob: float,                        # chance the world's crowd keeps left (crowd.traffic_side)
    park_kinematic: int,                             # 0: parked slots stay DYNAMIC, joints on (solved)
    # scratch
    perm: wp.array2d(dtype=wp.int32),                # (N, C)
    # outputs: model and state
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_flags: wp.array(dtype=wp.int32),             # Model.body_flags: parked slots KINEMATIC
    joint_enabled: wp.array(dtype=wp.bool),           # Model.joint_enabled: parked slots' joints off
    joint_X_p: wp.array(dtype=wp.transform),
    shape_transform: wp.array(dtype=wp.transform),
    shape_scale: wp.array(dtype=wp.vec3),
    shape_collision_radius: wp.array(dtype=float),
    # outputs: world and crowd state
    world_layout: wp.array(dtype=wp.int32),
    world_episode: wp.array(dtype=wp.int32),
    world_density: wp.array(dtype=float),
    world_num_peds: wp.array(dtype=wp.int32),
    box_pose: wp.array2d(dtype=wp.vec3),
    box_half: wp.array2d(dtype=wp.vec3),
    ped_active: wp.array2d(dtype=wp.int32),
    ped_flags: wp.array2d(dtype=wp.int32),
    ped_goal: wp.array2d(dtype=wp.vec2),
    ped_desired_speed: wp.array2d(dtype=float),
    ped_stream: wp.array2d(dtype=wp.vec4),
    ped_lateral: wp.array2d(dtype=float),
    ped_direction: wp.array2d(dtype=wp.int32),
    world_lane_side: wp.array(dtype=float),          # +1 right-hand traffic, -1 left-hand
    world_inattentive_fraction: wp.array(dtype=float),  # the episode's chance that a walker ignores the robot
    spawn_clamped: wp.array(dtype=wp.int32),         # (1,) worlds that got fewer people than asked
    robot_contact_force: wp.array(dtype=wp.vec2),    # the drive's sensed contact force: cleared
):
    w = wp.tid()
    if reset_mask[w] == 0:
        return
    cnt = reset_count[w] + 1
    reset_count[w] = cnt
    robot_contact_force[w] = wp.vec2(0.0, 0.0)
    rng = wp.rand_init(seed, world_rng_key(w, cnt, forced_rng_key[w]))
    L = layout_free_area.shape[0]
    lay = forced_layout[w]
    if lay < 0:
        lay = wp.randi(rng, 0, L)
    ep = forced_episode[w]
    if ep < 0:
        ep = wp.randi(rng, 0, num_episodes)
    world_layout[w] = lay
    world_episode[w] = ep
    rho = density_lo[w] + (density_hi[w] - density_lo[w]) * wp.randf(rng)
    world_density[w] = rho
    # the traffic side from a stream of its own: "right" and "left" leave the draws above and below as they were
    rng_side = wp.rand_init(seed + 7919, world_rng_key(w, cnt, forced_rng_key[w]))
    lane_side = float(1.0)
    if wp.randf(rng_side) < left_traffic_prob:
        lane_side = -1.0
    world_lane_side[w] = lane_side
    # the share of inattentive walkers from a stream of its own too: a fixed share (lo == hi) draws nothing
    inattentive_fraction = inattentive_lo
    if inattentive_hi > inattentive_lo:
        rng_att = wp.rand_init(seed + 15485863, world_rng_key(w, cnt, forced_rng_key[w]))
        inattentive_fraction = inattentive_lo + (inattentive_hi - inattentive_lo) * wp.randf(rng_att)
    world_inattentive_fraction[w] = inattentive_fraction

    # static geometry
    for b in range(box_pose.shape[1]):
        bp = layout_box_pose[lay, b]
        h = layout_box_half[lay, b]
        box_pose[w, b] = bp
        box_half[w, b] = h
        s = box_shape[w, b]
        if h[0] > 0.0:
            shape_transform[s] = wp.transform(wp.vec3(bp[0], bp[1], h[2]), quat_yaw(bp[2]))
            shape_scale[s] = h
            shape_collision_radius[s] = wp.length(h)
        else:
            shape_transform[s] = wp.transform(wp.vec3(0.0, 0.0, -100.0 - float(b)), wp.quat_identity())
            shape_scale[s] = wp.vec3(0.01, 0.01, 0.01)
            shape_collision_radius[s] = 0.02

    # robot
    st = episode_start[lay, ep]
    gl = episode_goal[lay, ep]
    rb = robot_body[w]
    body_q[rb] = wp.transform(wp.vec3(st[0], st[1], robot_z), quat_yaw(st[2]))
    body_qd[rb] = wp.spatial_vector()

    # crowd: how many, then a draw without replacement from the clear lattice points
    P = ped_active.shape[1]
    want = int(wp.round(rho * layout_free_area[lay]))
    nc = layout_num_candidates[lay]
    nfree = int(0)
    s0 = wp.vec2(st[0], st[1])
    for c in range(nc):
        q = layout_candidates[lay, c]
        if wp.length(q - s0) > clear_radius and wp.length(q - gl) > clear_radius:
            perm[w, nfree] = c
            nfree += 1
    n = wp.min(want, wp.min(P, nfree))
    if n < want:
        wp.atomic_add(spawn_clamped, 0, 1)
    world_num_peds[w] = n
    ns = layout_num_streams[lay]
    for p in range(P):
        tb = ped_first_body[w, p]
        jr = ped_root_joint[w, p]
        if p >= n:
            park = wp.vec3(100.0 + 2.0 * float(p), 0.0, PARK_DEPTH_M)
            joint_X_p[jr] = wp.transform(wp.vec3(0.0, 0.0, PARK_DEPTH_M), wp.quat_identity())
            for part in range(3):
                body_q[tb + part] = wp.transform(park, wp.quat_identity())
                body_qd[tb + part] = wp.spatial_vector()
                if park_kinematic != 0:
                    body_flags[tb + part] = BODY_KINEMATIC
                    joint_enabled[jr + part] = False      # root, left hip, right hip (built in that order)
                else:                                     # held 50 m down by the root anchor, and solved
                    body_flags[tb + part] = BODY_DYNAMIC
                    joint_enabled[jr + part] = True
            ped_active[w, p] = 0
            continue
        k = p + wp.randi(rng, 0, nfree - p)              # partial Fisher-Yates
        tmp = perm[w, p]
        perm[w, p] = perm[w, k]
        perm[w, k] = tmp
        q = layout_candidates[lay, perm[w, p]] + wp.vec2(wp.randf(rng, -0.02, 0.02), wp.randf(rng, -0.02, 0.02))
        flags = int(0)
        if wp.randf(rng) < standing_fraction:
            flags = flags | FLAG_STANDING
        if wp.randf(rng) < inattentive_fraction:
            flags = flags | FLAG_INATTENTIVE
        ped_flags[w, p] = flags
        ped_desired_speed[w, p] = wp.clamp(speed_mean + speed_std * wp.randn(rng), speed_min, speed_max)
        # nearest stream axis, lateral offset kept as the lane
        best = float(1.0e9)
        axis = wp.vec4(q[0] - 1.0, q[1], q[0] + 1.0, q[1])
        for si in range(ns):
            ax = layout_streams[lay, si]
            dd = seg_dist(q, wp.vec2(ax[0], ax[1]), wp.vec2(ax[2], ax[3]))
            if dd < best:
                best = dd
                axis = ax
        a = wp.vec2(axis[0], axis[1])
        t = wp.normalize(wp.vec2(axis[2], axis[3]) - a)
        lateral = wp.dot(q - a, wp.vec2(-t[1], t[0]))
        direction = int(1)
        if bidirectional != 0 and lateral * lane_side > 0.0:   # the half on the axis's left (right when
            # keeping left) walks the other way: lanes from the start
            direction = -1
        ped_stream[w, p] = axis
        ped_lateral[w, p] = lateral
        ped_direction[w, p] = direction
        yaw = wp.atan2(t[1], t[0])
        if direction < 0:
            yaw = yaw + wp.pi
        if (flags & FLAG_STANDING) != 0:
            ped_goal[w, p] = q
            yaw = wp.randf(rng, -wp.pi, wp.pi)
        else:
            ped_goal[w, p] = stream_goal(axis, lateral, direction)
        rot = quat_yaw(yaw)
        joint_X_p[jr] = wp.transform(wp.vec3(0.0, 0.0, hip_height), wp.quat_identity())
        body_q[tb] = wp.transform(wp.vec3(q[0], q[1], hip_height), rot)
        for side in range(2):
            off = wp.quat_rotate(rot, wp.vec3(0.0, hip_offset * (2.0 * float(side) - 1.0), 0.0))
            body_q[tb + 1 + side] = wp.transform(wp.vec3(q[0], q[1], hip_height) + off, rot)
        for part in range(3):
            body_qd[tb + part] = wp.spatial_vector()
            body_flags[tb + part] = BODY_DYNAMIC
            joint_enabled[jr + part] = True
        ped_active[w, p] = 1


@wp.kernel
def randomize_worlds(
    reset_mask: wp.array(dtype=wp.int32),
    seed: int,
    reset_count: wp.array(dtype=wp.int32),           # already bumped by reset_worlds for this reset
    forced_rng_key: wp.array(dtype=wp.int32),
    robot_body: wp.array(dtype=wp.int32),
    robot_mass0_kg: wp.array(dtype=float),           # nominal mass and inertia of each world's robot,
    robot_inertia0: wp.array(dtype=wp.mat33),
    robot_inv_mass0: wp.array(dtype=float),          # and their inverses as the model has them
    robot_inv_inertia0: wp.array(dtype=wp.mat33),
    mass_scale_lo: float,
    mass_scale_hi: float,
    latency_prob: float,
    traction_scale_lo: float,
    traction_scale_hi: float,
    noise_scale_lo: float,
    noise_scale_hi: float,
    # outputs
    body_mass: wp.array(dtype=float),
    body_inv_mass: wp.array(dtype=float),
    body_inertia: wp.array(dtype=wp.mat33),
    body_inv_inertia: wp.array(dtype=wp.mat33),
    robot_mass_scale: wp.array(dtype=float),
    action_latency_steps: wp.array(dtype=wp.int32),
    robot_traction_scale: wp.array(dtype=float),     # x the drive's acceleration limit
    depth_noise_scale: wp.array(dtype=float),        # x the camera's noise std and dropout probability
):
    """Domain randomisation of the worlds being reset, from their own RNG stream (separate from the crowd's).

    The draws come in a fixed order (mass, latency, traction, noise); a factor added later draws after the
    others, so the earlier factors of a world keep their values."""
    w = wp.tid()
    if reset_mask[w] == 0:
        return
    rng = wp.rand_init(seed + 104729, world_rng_key(w, reset_count[w], forced_rng_key[w]))   # its own stream
    k = mass_scale_lo + (mass_scale_hi - mass_scale_lo) * wp.randf(rng)
    rb = robot_body[w]
    # the inverses scale the model's own (not wp.inverse of the scaled value): at k = 1 every value is the
    # nominal one bit for bit, so a run with randomisation on but a factor at 1 is the nominal run
    inv_k = 1.0 / k
    body_mass[rb] = robot_mass0_kg[w] * k
    body_inv_mass[rb] = robot_inv_mass0[w] * inv_k
    body_inertia[rb] = robot_inertia0[w] * k
    body_inv_inertia[rb] = robot_inv_inertia0[w] * inv_k
    robot_mass_scale[w] = k
    lat = int(0)
    if wp.randf(rng) < latency_prob:
        lat = 1
    action_latency_steps[w] = lat
    robot_traction_scale[w] = traction_scale_lo + (traction_scale_hi - traction_scale_lo) * wp.randf(rng)
    depth_noise_scale[w] = noise_scale_lo + (noise_scale_hi - noise_scale_lo) * wp.randf(rng)


@wp.kernel
def detect_blowups(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_world_start: wp.array(dtype=wp.int32),
    max_speed: float,
    bad_world: wp.array(dtype=wp.int32),
    blowup_count: wp.array(dtype=wp.int32),          # (1,) total worlds reset for blow-ups
):
    """Flag worlds with a non-finite or exploding body (speed > max_speed); they are reset and counted."""
    w = wp.tid()
    bad = int(0)
    for b in range(body_world_start[w], body_world_start[w + 1]):
        X = body_q[b]
        v = body_qd[b]
        for k in range(7):
            if not wp.isfinite(X[k]):
                bad = 1
        for k in range(6):
            if not wp.isfinite(v[k]):
                bad = 1
        if bad == 0:
            lin = wp.spatial_top(v)
            if wp.length(lin) > max_speed:
                bad = 1
    bad_world[w] = bad
    if bad != 0:
        wp.atomic_add(blowup_count, 0, 1)
