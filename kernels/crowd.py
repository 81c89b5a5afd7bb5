"""Social force crowd (Helbing & Molnar 1995, Phys. Rev. E 51:4282; body terms of Helbing, Farkas &
Vicsek 2000, Nature 407:487) as Warp kernels, one thread per pedestrian.

Each pedestrian i with desired speed v0_i toward its goal feels
    f_i = m (v0_i e_i - v_i) / tau                                          (drive)
        + sum_j [A exp((r_ij - d_ij) / B) + k g(r_ij - d_ij)] n_ij w(phi_ij)  (other people)
        + sum_W [A_w exp((r_i - d_iW) / B_w) + k g(r_i - d_iW)] n_iW        (walls, pillars, benches)
        + A_r exp((r_i + R - d_ir) / B_r) n_ir w(phi_ir)                    (the robot; not if inattentive)
with g(x) = max(x, 0) and the anisotropy w(phi) = lambda + (1 - lambda) (1 + cos phi) / 2. The force acts on
the torso body through ``State.body_f``; legs follow through the soft hips, and bodies touch through the
physics (Newton's contacts between people and walls; our compliant contact with the robot).
Standing pedestrians (waiting, as on a platform) hold an anchor: their desired velocity is
min(v0, |anchor - x| / tau) toward it, so a push displaces them and they step back.
"""

import warp as wp

from kernels.geometry import closest_point_obb_2d, signed_distance_obb_2d, wrap_angle, yaw_of

FLAG_STANDING = wp.constant(1)
FLAG_INATTENTIVE = wp.constant(2)


@wp.func
def anisotropy(lam: float, e: wp.vec2, n_from_other: wp.vec2):
    cos_phi = -wp.dot(e, n_from_other)
    return lam + (1.0 - lam) * 0.5 * (1.0 + cos_phi)


@wp.kernel
def social_force(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    ped_first_body: wp.array2d(dtype=wp.int32),
    ped_active: wp.array2d(dtype=wp.int32),
    ped_flags: wp.array2d(dtype=wp.int32),
    ped_goal: wp.array2d(dtype=wp.vec2),
    ped_desired_speed: wp.array2d(dtype=float),
    robot_body: wp.array(dtype=wp.int32),
    box_pose: wp.array2d(dtype=wp.vec3),
    box_half: wp.array2d(dtype=wp.vec3),
    ped_mass: float,
    ped_radius: float,
    robot_radius: float,
    tau: float,
    A: float,
    B: float,
    k_body: float,
    A_wall: float,
    B_wall: float,
    A_robot: float,
    B_robot: float,
    lam: float,
    max_force: float,
    yaw_kp: float,
    yaw_kd: float,
    ped_drive: wp.array2d(dtype=wp.spatial_vector),  # out: wrench on the torso, applied every substep
):
    w, i = wp.tid()
    ped_drive[w, i] = wp.spatial_vector()
    if ped_active[w, i] == 0:
        return
    bi = ped_first_body[w, i]
    Xi = body_q[bi]
    pi3 = wp.transform_get_translation(Xi)
    xi = wp.vec2(pi3[0], pi3[1])
    vi3 = wp.spatial_top(body_qd[bi])
    vi = wp.vec2(vi3[0], vi3[1])
    to_goal = ped_goal[w, i] - xi
    dg = wp.length(to_goal)
    e = wp.vec2(0.0, 0.0)
    if dg > 1.0e-4:
        e = to_goal / dg
    v0 = ped_desired_speed[w, i]
    flags = ped_flags[w, i]
    if (flags & FLAG_STANDING) != 0:
        v0 = wp.min(v0, dg / tau)
    f = (e * v0 - vi) * (ped_mass / tau)
    # other people
    for j in range(ped_active.shape[1]):
        if j == i or ped_active[w, j] == 0:
            continue
        pj = wp.transform_get_translation(body_q[ped_first_body[w, j]])
        dvec = xi - wp.vec2(pj[0], pj[1])
        d = wp.length(dvec)
        if d > 3.0 or d < 1.0e-6:
            continue
        n = dvec / d
        overlap = 2.0 * ped_radius - d
        mag = A * wp.exp(overlap / B) + k_body * wp.max(overlap, 0.0)
        f = f + n * (mag * anisotropy(lam, e, n))
    # static geometry
    for b in range(box_pose.shape[1]):
        h = box_half[w, b]
        if h[0] <= 0.0:
            continue
        bp = box_pose[w, b]
        c = wp.vec2(bp[0], bp[1])
        sd = signed_distance_obb_2d(xi, c, bp[2], h[0], h[1])
        if sd > 2.0:
            continue
        q = closest_point_obb_2d(xi, c, bp[2], h[0], h[1])
        dvec = xi - q
        dl = wp.length(dvec)
        n = wp.vec2(0.0, 0.0)
        if dl > 1.0e-6:
            n = dvec / dl
            if sd < 0.0:
                n = -n
        overlap = ped_radius - sd
        mag = A_wall * wp.exp(overlap / B_wall) + k_body * wp.max(overlap, 0.0)
        f = f + n * mag
    # the robot
    if (flags & FLAG_INATTENTIVE) == 0:
        pr = wp.transform_get_translation(body_q[robot_body[w]])
        dvec = xi - wp.vec2(pr[0], pr[1])
        d = wp.length(dvec)
        if d > 1.0e-6 and d < 4.0:
            n = dvec / d
            f = f + n * (A_robot * wp.exp((ped_radius + robot_radius - d) / B_robot) * anisotropy(lam, e, n))
    fm = wp.length(f)
    if fm > max_force:
        f = f * (max_force / fm)
    # turn to face the walking direction (cosmetic for the physics, matters for where the legs are)
    yaw = yaw_of(wp.transform_get_rotation(Xi))
    heading = yaw
    if wp.length(vi) > 0.2:
        heading = wp.atan2(vi[1], vi[0])
    elif dg > 0.3:
        heading = wp.atan2(e[1], e[0])
    omega = wp.spatial_bottom(body_qd[bi])[2]
    tz = yaw_kp * wrap_angle(heading - yaw) - yaw_kd * omega
    ped_drive[w, i] = wp.spatial_vector(wp.vec3(f[0], f[1], 0.0), wp.vec3(0.0, 0.0, tz))


@wp.kernel
def apply_ped_drive(
    ped_first_body: wp.array2d(dtype=wp.int32),
    ped_drive: wp.array2d(dtype=wp.spatial_vector),
    body_f: wp.array(dtype=wp.spatial_vector),
):
    """Hold the 100 Hz social-force wrench over the substeps of one physics step."""
    w, i = wp.tid()
    b = ped_first_body[w, i]
    body_f[b] = body_f[b] + ped_drive[w, i]


@wp.func
def stream_goal(axis: wp.vec4, lateral: float, direction: int):
    a = wp.vec2(axis[0], axis[1])
    b = wp.vec2(axis[2], axis[3])
    t = wp.normalize(b - a)
    nrm = wp.vec2(-t[1], t[0])
    end = b
    if direction < 0:
        end = a
    return end + nrm * lateral


@wp.kernel
def update_goals(
    body_q: wp.array(dtype=wp.transform),
    ped_first_body: wp.array2d(dtype=wp.int32),
    ped_active: wp.array2d(dtype=wp.int32),
    ped_flags: wp.array2d(dtype=wp.int32),
    ped_stream: wp.array2d(dtype=wp.vec4),          # (x0, y0, x1, y1) of the pedestrian's stream axis
    ped_lateral: wp.array2d(dtype=float),           # lateral offset from the axis [m]
    ped_direction: wp.array2d(dtype=wp.int32),      # +1: toward (x1, y1); -1: toward (x0, y0)
    reached_radius: float,
    ped_goal: wp.array2d(dtype=wp.vec2),
):
    """Walking pedestrians that reached their goal turn round and head for the other end of their stream."""
    w, i = wp.tid()
    if ped_active[w, i] == 0 or (ped_flags[w, i] & FLAG_STANDING) != 0:
        return
    p = wp.transform_get_translation(body_q[ped_first_body[w, i]])
    if wp.length(ped_goal[w, i] - wp.vec2(p[0], p[1])) > reached_radius:
        return
    d = -ped_direction[w, i]
    ped_direction[w, i] = d
    ped_goal[w, i] = stream_goal(ped_stream[w, i], ped_lateral[w, i], d)


@wp.kernel
def mean_walking_speed(
    body_qd: wp.array(dtype=wp.spatial_vector),
    ped_first_body: wp.array2d(dtype=wp.int32),
    ped_active: wp.array2d(dtype=wp.int32),
    ped_flags: wp.array2d(dtype=wp.int32),
    speed_sum: wp.array(dtype=float),               # (N,) accumulated planar speed of walkers
    count: wp.array(dtype=float),
):
    w, i = wp.tid()
    if ped_active[w, i] == 0 or (ped_flags[w, i] & FLAG_STANDING) != 0:
        return
    v = wp.spatial_top(body_qd[ped_first_body[w, i]])
    wp.atomic_add(speed_sum, w, wp.sqrt(v[0] * v[0] + v[1] * v[1]))
    wp.atomic_add(count, w, 1.0)
