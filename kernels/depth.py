"""Depth camera kernels: camera poses, pinhole rays, range gating, sensor noise and the frame history.

Stateless: arrays in, arrays out. Nothing here imports the project; the Python owner of the buffers is
``warpcrowd.sensors.DepthSensor``.

Conventions
-----------
* World: z up, metres. Robot body frame: +x forward, +y left, yaw about +z.
* Camera frame (Newton ``SensorCamera`` / USD / OpenGL convention): looks along its local -z, +y up, +x right.
* Views are world-major: view ``v = w * num_cams + c`` (world ``w``, camera ``c``).
* Pixel ``(py, px)``: row 0 is the top row; the ray goes through the pixel centre ``(px + 0.5, py + 0.5)``.
* Depth is z-depth (distance along the optical axis, like an Intel RealSense), in metres; 0 marks an
  invalid pixel (no return, nearer than the minimum or beyond the maximum range, or dropped out).
* Camera mount: ``mount_pos = (forward, left, height)``: the first two in the robot's yaw frame from the
  robot centre, the third measured from the floor (not from the body origin). Only the robot's yaw turns
  the camera: the base is planar, so roll/pitch of the body (solver jitter) must not shake the image.
  ``mount_rot`` rotates the camera frame into the robot's yaw frame (it holds the camera's own yaw
  offset and its pitch).
"""

from __future__ import annotations

import warp as wp

from kernels.geometry import yaw_of


# --------------------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------------------


@wp.func
def camera_pose(robot_xy: wp.vec2, robot_yaw: float, mount_pos: wp.vec3, mount_rot: wp.quat) -> wp.transform:
    """World pose of a camera rigidly mounted on a planar robot at ``robot_xy`` [m] heading ``robot_yaw`` [rad]."""
    c = wp.cos(robot_yaw)
    s = wp.sin(robot_yaw)
    p = wp.vec3(robot_xy[0] + c * mount_pos[0] - s * mount_pos[1],
                robot_xy[1] + s * mount_pos[0] + c * mount_pos[1],
                mount_pos[2])
    q_yaw = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), robot_yaw)
    return wp.transform(p, wp.mul(q_yaw, mount_rot))


@wp.kernel
def camera_transforms_kernel(
    body_q: wp.array(dtype=wp.transform),
    robot_body: wp.array(dtype=wp.int32),
    mount_pos: wp.array(dtype=wp.vec3),
    mount_rot: wp.array(dtype=wp.quat),
    out_camera_tf: wp.array(dtype=wp.transformf),
):
    """One thread per view (world-major): camera pose from the robot body's pose."""
    w, c = wp.tid()
    num_cams = mount_pos.shape[0]
    X = body_q[robot_body[w]]
    p = wp.transform_get_translation(X)
    yaw = yaw_of(wp.transform_get_rotation(X))
    out_camera_tf[w * num_cams + c] = camera_pose(wp.vec2(p[0], p[1]), yaw, mount_pos[c], mount_rot[c])


@wp.kernel(enable_backward=False)
def robot_planar_pose_kernel(
    body_q: wp.array(dtype=wp.transform),
    robot_body: wp.array(dtype=wp.int32),
    out_pose: wp.array(dtype=wp.vec3),
):
    """(x [m], y [m], yaw [rad]) of each world's robot body."""
    w = wp.tid()
    X = body_q[robot_body[w]]
    p = wp.transform_get_translation(X)
    out_pose[w] = wp.vec3(p[0], p[1], yaw_of(wp.transform_get_rotation(X)))


@wp.kernel(enable_backward=False)
def bvh_group_roots_kernel(bvh_id: wp.uint64, out_group_roots: wp.array(dtype=wp.int32)):
    """Root node of each group (world) of a grouped BVH, after it was rebuilt in place."""
    g = wp.tid()
    out_group_roots[g] = wp.bvh_get_group_root(bvh_id, g)


# --------------------------------------------------------------------------------------------------
# Rays
# --------------------------------------------------------------------------------------------------


@wp.kernel(enable_backward=False)
def pinhole_rays_kernel(
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    out_rays: wp.array4d(dtype=wp.vec3f),
):
    """Camera-space rays of an undistorted pinhole (intrinsics in pixels), layout of ``SensorCamera``:
    ``out_rays[py, px, 0, 0]`` origin (0), ``out_rays[py, px, 0, 1]`` unit direction (-z forward)."""
    py, px = wp.tid()
    d = wp.vec3f((float(px) + 0.5 - cx) / fx, (cy - (float(py) + 0.5)) / fy, -1.0)
    out_rays[py, px, 0, 0] = wp.vec3f(0.0)
    out_rays[py, px, 0, 1] = wp.normalize(d)


@wp.kernel
def world_rays_kernel(
    camera_tf: wp.array(dtype=wp.transformf),
    camera_rays: wp.array4d(dtype=wp.vec3f),
    views_per_world: int,
    out_origin: wp.array(dtype=wp.vec3),
    out_dir: wp.array(dtype=wp.vec3),
    out_world: wp.array(dtype=wp.int32),
):
    """World-space rays for ``newton.intersect_ray``, flattened as ``(view, py, px)``."""
    v, py, px = wp.tid()
    h = camera_rays.shape[0]
    wd = camera_rays.shape[1]
    i = (v * h + py) * wd + px
    X = camera_tf[v]
    out_origin[i] = wp.transform_point(X, camera_rays[py, px, 0, 0])
    out_dir[i] = wp.normalize(wp.transform_vector(X, camera_rays[py, px, 0, 1]))
    out_world[i] = v / views_per_world


# --------------------------------------------------------------------------------------------------
# Differentiable ray casting (people, boxes, floor)
# --------------------------------------------------------------------------------------------------
# The renderer (Newton's SensorCamera / intersect_ray) walks a BVH in a while loop: fast, but not
# differentiable. This caster tests every shape of a ray's world by brute force with closed-form hits, so
# wp.Tape gives d(distance)/d(body poses, camera pose). The nearest hit is found (``nearest_hit``) and its
# distance computed again outside the loops: Warp's adjoint does not replay a dynamic loop's carried values.
# Non-differentiable (piecewise constant) parts: which shape is nearest, hit or miss, the range gate.

RAY_HIT_PERSON = wp.constant(0)
RAY_HIT_BOX = wp.constant(1)
RAY_HIT_FLOOR = wp.constant(2)


@wp.func
def ray_capsule_distance(o: wp.vec3, d: wp.vec3, r: float, hh: float) -> float:
    """Entry distance of the unit-direction ray o + t d (t >= 0) into a capsule along local z (half height
    hh of the cylinder part, radius r), in its local frame; -1 on a miss or from inside."""
    best = float(1.0e10)
    a = d[0] * d[0] + d[1] * d[1]
    if a > 1.0e-12:
        b = o[0] * d[0] + o[1] * d[1]
        c = o[0] * o[0] + o[1] * o[1] - r * r
        disc = b * b - a * c
        if disc >= 0.0:
            t = (-b - wp.sqrt(disc)) / a
            if t >= 0.0 and wp.abs(o[2] + t * d[2]) <= hh:
                best = t
    for k in range(2):
        zc = hh
        if k == 1:
            zc = -hh
        oc = o - wp.vec3(0.0, 0.0, zc)
        b = wp.dot(oc, d)
        c = wp.dot(oc, oc) - r * r
        disc = b * b - c
        if disc >= 0.0:
            t = -b - wp.sqrt(disc)
            zh = o[2] + t * d[2]
            if t >= 0.0 and t < best and ((k == 0 and zh >= hh) or (k == 1 and zh <= -hh)):
                best = t
    if best < 1.0e9:
        return best
    return -1.0


@wp.func
def ray_box_distance(o: wp.vec3, d: wp.vec3, half: wp.vec3) -> float:
    """Entry distance of the ray o + t d (t >= 0) into an axis-aligned box of half extents ``half`` centred at
    the origin (slab method); -1 on a miss or from inside."""
    t_near = float(-1.0e10)
    t_far = float(1.0e10)
    for i in range(3):
        if wp.abs(d[i]) < 1.0e-9:
            if o[i] < -half[i] or o[i] > half[i]:
                return -1.0
        else:
            t1 = (-half[i] - o[i]) / d[i]
            t2 = (half[i] - o[i]) / d[i]
            t_near = wp.max(t_near, wp.min(t1, t2))
            t_far = wp.min(t_far, wp.max(t1, t2))
    if t_near > t_far or t_near < 0.0:
        return -1.0
    return t_near


@wp.func
def part_hit(body_q: wp.array(dtype=wp.transform), body: int, offset_z: float, o: wp.vec3, d: wp.vec3,
             r: float, hh: float) -> float:
    X = wp.transform_multiply(body_q[body], wp.transform(wp.vec3(0.0, 0.0, offset_z), wp.quat_identity()))
    inv = wp.transform_inverse(X)
    return ray_capsule_distance(wp.transform_point(inv, o), wp.transform_vector(inv, d), r, hh)


@wp.func
def box_hit(pose: wp.vec3, half: wp.vec3, o: wp.vec3, d: wp.vec3) -> float:
    """Boxes stand on the floor (centre height = half height), rotated by pose[2] about z."""
    X = wp.transform(wp.vec3(pose[0], pose[1], half[2]), wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), pose[2]))
    inv = wp.transform_inverse(X)
    return ray_box_distance(wp.transform_point(inv, o), wp.transform_vector(inv, d), half)


@wp.func
def nearest_hit(o: wp.vec3, d: wp.vec3, w: int, body_q: wp.array(dtype=wp.transform),
                ped_first_body: wp.array2d(dtype=wp.int32), ped_active: wp.array2d(dtype=wp.int32),
                part_half_height: wp.array(dtype=float), part_radius: wp.array(dtype=float),
                part_offset_z: wp.array(dtype=float), box_pose: wp.array2d(dtype=wp.vec3),
                box_half: wp.array2d(dtype=wp.vec3), floor: int):
    """(kind, index) of the nearest shape the ray hits in world w: RAY_HIT_PERSON with index 3 p + part,
    RAY_HIT_BOX with the box slot, RAY_HIT_FLOOR, or (-1, -1). A function: its result is replayed in the
    adjoint, the loops' carried values would not be (see kernels.contact.peak_over_people)."""
    best = float(1.0e10)
    kind = int(-1)
    index = int(-1)
    for p in range(ped_first_body.shape[1]):
        if ped_active[w, p] == 0:
            continue
        for part in range(3):
            t = part_hit(body_q, ped_first_body[w, p] + part, part_offset_z[part], o, d, part_radius[part],
                         part_half_height[part])
            if t >= 0.0 and t < best:
                best = t
                kind = RAY_HIT_PERSON
                index = p * 3 + part
    for b in range(box_pose.shape[1]):
        h = box_half[w, b]
        if h[0] <= 0.0:
            continue
        t = box_hit(box_pose[w, b], h, o, d)
        if t >= 0.0 and t < best:
            best = t
            kind = RAY_HIT_BOX
            index = b
    if floor != 0 and d[2] < -1.0e-9 and o[2] > 0.0:
        t = -o[2] / d[2]
        if t < best:
            kind = RAY_HIT_FLOOR
            index = 0
    return kind, index


@wp.kernel
def cast_rays_kernel(
    ray_origin: wp.array(dtype=wp.vec3),
    ray_dir: wp.array(dtype=wp.vec3),               # unit directions
    ray_world: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.transform),
    ped_first_body: wp.array2d(dtype=wp.int32),     # (N, P) torso; legs at +1, +2
    ped_active: wp.array2d(dtype=wp.int32),
    part_half_height: wp.array(dtype=float),        # (3,) torso, leg, leg
    part_radius: wp.array(dtype=float),
    part_offset_z: wp.array(dtype=float),
    box_pose: wp.array2d(dtype=wp.vec3),            # (N, B) cx, cy, yaw
    box_half: wp.array2d(dtype=wp.vec3),            # (N, B); hx <= 0: empty slot
    floor: int,                                     # 1: the plane z = 0 is seen too
    out_dist: wp.array(dtype=float),                # distance along the ray [m]; -1 = miss
):
    """Differentiable ray cast against a world's pedestrian capsules, static boxes and the floor."""
    i = wp.tid()
    w = ray_world[i]
    o = ray_origin[i]
    d = ray_dir[i]
    kind, index = nearest_hit(o, d, w, body_q, ped_first_body, ped_active, part_half_height, part_radius,
                              part_offset_z, box_pose, box_half, floor)
    # the nearest hit's distance once more, outside the loops, so that it has an adjoint
    dist = float(-1.0)
    if kind == RAY_HIT_PERSON:
        p = index / 3
        part = index - 3 * p
        dist = part_hit(body_q, ped_first_body[w, p] + part, part_offset_z[part], o, d, part_radius[part],
                        part_half_height[part])
    elif kind == RAY_HIT_BOX:
        dist = box_hit(box_pose[w, index], box_half[w, index], o, d)
    elif kind == RAY_HIT_FLOOR:
        dist = -o[2] / d[2]
    out_dist[i] = dist


# --------------------------------------------------------------------------------------------------
# Range gating
# --------------------------------------------------------------------------------------------------


@wp.kernel(enable_backward=False)
def gate_forward_depth_kernel(
    raw_z: wp.array3d(dtype=wp.float32),
    min_range: float,
    max_range: float,
    out_z: wp.array3d(dtype=wp.float32),
):
    """z-depth [m] with pixels outside [min_range, max_range] (and misses, which arrive as 0) set to 0."""
    v, py, px = wp.tid()
    z = raw_z[v, py, px]
    if z < min_range or z > max_range or z <= 0.0:
        z = 0.0
    out_z[v, py, px] = z


@wp.kernel
def ray_distance_to_gated_z_kernel(
    ray_dist: wp.array(dtype=float),
    camera_rays: wp.array4d(dtype=wp.vec3f),
    min_range: float,
    max_range: float,
    out_z: wp.array3d(dtype=wp.float32),
):
    """``intersect_ray`` distances (-1 = miss) to gated z-depth [m]: z = distance * cos(angle to the axis)."""
    v, py, px = wp.tid()
    h = camera_rays.shape[0]
    wd = camera_rays.shape[1]
    t = ray_dist[(v * h + py) * wd + px]
    z = float(0.0)
    if t > 0.0:
        z = t * (-camera_rays[py, px, 0, 1][2])
    if z < min_range or z > max_range:
        z = 0.0
    out_z[v, py, px] = z


# --------------------------------------------------------------------------------------------------
# Noise and history
# --------------------------------------------------------------------------------------------------


_HASH_M1 = wp.constant(wp.uint32(0x7FEB352D))
_HASH_M2 = wp.constant(wp.uint32(0x846CA68B))
_LOW31 = wp.constant(wp.uint32(0x7FFFFFFF))


@wp.func
def hash_u32(x: wp.uint32) -> wp.uint32:
    """lowbias32 integer hash (C. Wellons): decorrelates (seed, world, frame) before ``wp.rand_init``."""
    x = x ^ (x >> wp.uint32(16))
    x = x * _HASH_M1
    x = x ^ (x >> wp.uint32(15))
    x = x * _HASH_M2
    x = x ^ (x >> wp.uint32(16))
    return x


@wp.func
def noise_stream_seed(seed: int, world: int, frame: int) -> int:
    """Seed of the counter-based stream of one world's frame; pixels are the stream offsets."""
    h = hash_u32(wp.uint32(seed))
    h = hash_u32(h ^ wp.uint32(world))
    h = hash_u32(h ^ wp.uint32(frame))
    return wp.int32(h & _LOW31)


@wp.kernel(enable_backward=False)
def noise_and_push_history_kernel(
    depth_z: wp.array3d(dtype=wp.float32),
    seed: int,
    frame_counter: wp.array(dtype=wp.int32),
    noise_std_m_per_m2: float,
    dropout_prob: float,
    noise_scale: wp.array(dtype=float),              # per world x noise std and dropout (randomization)
    min_range: float,
    max_range: float,
    reset: wp.array(dtype=wp.int32),
    out_noisy_z: wp.array3d(dtype=wp.float32),
    history: wp.array4d(dtype=wp.float32),
):
    """Sensor model + history push, one thread per (world, camera, row, column).

    Noise (structured-light/stereo model): each valid pixel drops out (0) with ``dropout_prob``; the others get
    ``z' = z + N(0, (c z^2)^2)``, clamped to [min_range, max_range] so that noise never turns a valid pixel
    invalid; world w's c and dropout probability are scaled by ``noise_scale[w]`` (domain randomisation).
    Draws are counter based: ``wp.rand_init(hash(seed, world, frame_counter[world]), pixel)``, so a world's
    frames are reproducible and independent of how many worlds run.

    ``history`` is ``(N, K * C, H, W)``, channel ``k * C + c``, frame ``k = 0`` oldest, ``K - 1`` newest,
    values z / max_range in [0, 1] (0 invalid). It is a shift register (each thread moves its own pixel's
    K values), so the array is always in order and torch reads it without a gather. Worlds with
    ``reset[w] != 0`` get the new frame in all K slots.
    """
    w, c, py, px = wp.tid()
    num_cams = depth_z.shape[0] // frame_counter.shape[0]
    height = depth_z.shape[1]
    width = depth_z.shape[2]
    v = w * num_cams + c

    z = depth_z[v, py, px]
    if z > 0.0:
        # one stream per (world, frame), offset by the pixel: skipping draws of invalid pixels changes nothing else
        rng = wp.rand_init(noise_stream_seed(seed, w, frame_counter[w]), (c * height + py) * width + px)
        k = noise_scale[w]
        std = noise_std_m_per_m2 * k
        if wp.randf(rng) < dropout_prob * k:
            z = 0.0
        elif std > 0.0:
            z = wp.clamp(z + wp.randn(rng) * std * z * z, min_range, max_range)
    out_noisy_z[v, py, px] = z
    zn = z / max_range

    k_frames = history.shape[1] // num_cams
    if reset[w] != 0:
        for k in range(k_frames):
            history[w, k * num_cams + c, py, px] = zn
    else:
        for k in range(k_frames - 1):
            history[w, k * num_cams + c, py, px] = history[w, (k + 1) * num_cams + c, py, px]
        history[w, (k_frames - 1) * num_cams + c, py, px] = zn


@wp.kernel(enable_backward=False)
def end_frame_kernel(frame_counter: wp.array(dtype=wp.int32), reset: wp.array(dtype=wp.int32)):
    """After a push: advance each world's noise frame counter and clear its pending reset."""
    w = wp.tid()
    frame_counter[w] = frame_counter[w] + 1
    reset[w] = 0


@wp.kernel(enable_backward=False)
def or_mask_kernel(src: wp.array(dtype=wp.int32), dst: wp.array(dtype=wp.int32)):
    """dst[w] |= (src[w] != 0), for the first dst.shape[0] entries of src."""
    w = wp.tid()
    if src[w] != 0:
        dst[w] = 1
