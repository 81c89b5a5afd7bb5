"""Compliant robot contact (ISO/TS 15066 Annex A body model) and its per-world reduction.

Why our own contact model: with Newton's rigid XPBD contacts the reported force is impulse / dt, so an
impact's peak scales with 1/dt (1,252 / 2,464 / 4,887 N at 200 / 400 / 800 Hz for the same 17 Ns, see
DESIGN.md) and says nothing about harm. Here the robot's bumper touches people through a spring: the
human body region (ISO/TS 15066:2016 Table A.2 effective spring constant, e.g. lower leg 60 N/mm) in
series with the robot's foam bumper. An impact at relative speed v then peaks near v*sqrt(k_eff*mu)
(mu = reduced mass) and a quasi-static push reads the pushing force, independent of the substep.
Newton's solver never sees robot-person pairs (the robot shape has collision group 0); every force the
robot exchanges with people and walls comes from these kernels and is applied through ``State.body_f``.

Geometry: the robot is a vertical cylinder (radius R, z in [0, H]); each body part is a capsule. The part's
axis is clipped to the robot's height slab and the horizontal distance from the robot's axis to that
clipped segment gives the penetration. Contacts are horizontal (the robot is 0.5 m tall; people's parts
above it cannot be pressed down).
"""

import warp as wp

from kernels.geometry import segment_param_2d, yaw_of

# ISO/TS 15066:2016 Table A.2: quasi-static pain thresholds [N] and effective spring constants [N/m]
# per body region. Index = region id used in the kernels below.
REGION_NAMES = ("lower_leg", "thigh_knee", "pelvis", "abdomen", "chest")
REGION_PAIN_THRESHOLD_N = (130.0, 220.0, 180.0, 110.0, 140.0)
REGION_STIFFNESS_N_PER_M = (60.0e3, 50.0e3, 25.0e3, 10.0e3, 25.0e3)
NUM_REGIONS = len(REGION_NAMES)


@wp.func
def body_region(part: int, z: float, knee_height: float, hip_height: float):
    """Region id of a contact at height z [m] on a part (0 = torso, 1/2 = legs)."""
    if part > 0:
        if z < knee_height:
            return 0
        return 1
    if z < hip_height + 0.15:
        return 2
    if z < hip_height + 0.35:
        return 3
    return 4


@wp.func
def clip_segment_to_slab(a: wp.vec3, b: wp.vec3, z0: float, z1: float):
    """Clip segment ab to z in [z0, z1]; returns (a', b', valid) packed as (a', b') and a flag."""
    ta = float(0.0)
    tb = float(1.0)
    dz = b[2] - a[2]
    if wp.abs(dz) < 1.0e-9:
        if a[2] < z0 or a[2] > z1:
            return a, b, 0
        return a, b, 1
    t0 = (z0 - a[2]) / dz
    t1 = (z1 - a[2]) / dz
    lo = wp.min(t0, t1)
    hi = wp.max(t0, t1)
    ta = wp.max(ta, lo)
    tb = wp.min(tb, hi)
    if ta > tb:
        return a, b, 0
    return a + (b - a) * ta, a + (b - a) * tb, 1


@wp.kernel
def robot_person_contact(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_com: wp.array(dtype=wp.vec3),
    robot_body: wp.array(dtype=wp.int32),           # (N,)
    ped_first_body: wp.array2d(dtype=wp.int32),     # (N, P) torso body; legs follow at +1, +2
    ped_active: wp.array2d(dtype=wp.int32),
    part_half_height: wp.array(dtype=float),        # (3,) capsule half height (cylinder part) per part
    part_radius: wp.array(dtype=float),             # (3,)
    part_offset_z: wp.array(dtype=float),           # (3,) capsule centre z in the part body frame
    robot_radius: float,
    robot_height: float,
    bumper_stiffness: float,
    contact_damping: float,
    knee_height: float,
    hip_height: float,
    region_stiffness: wp.array(dtype=float),
    dt: float,
    # outputs (accumulated over the substeps of one control step)
    body_f: wp.array(dtype=wp.spatial_vector),
    ped_peak_N: wp.array2d(dtype=float),
    ped_peak_region: wp.array2d(dtype=wp.int32),
    ped_peak_dir_robot: wp.array2d(dtype=wp.vec2),  # unit vector robot->contact in the robot frame
    ped_contact_substeps: wp.array2d(dtype=wp.int32),
    ped_force_now_N: wp.array2d(dtype=float),       # this substep's force on the person (raw data)
    world_impulse_Ns: wp.array(dtype=float),
    region_peak_N: wp.array2d(dtype=float),         # (N, NUM_REGIONS)
    robot_contact_force: wp.array(dtype=wp.vec2),   # (N,) this substep's total force of people on the robot [N]
):
    w, p = wp.tid()
    ped_force_now_N[w, p] = 0.0
    if ped_active[w, p] == 0:
        return
    rb = robot_body[w]
    Xr = body_q[rb]
    rc = wp.transform_get_translation(Xr)
    ryaw = yaw_of(wp.transform_get_rotation(Xr))
    vr = wp.spatial_top(body_qd[rb])
    c_xy = wp.vec2(rc[0], rc[1])
    f_person = float(0.0)
    best_f = float(0.0)
    best_region = int(0)
    best_dir = wp.vec2(0.0, 0.0)
    for part in range(3):
        b = ped_first_body[w, p] + part
        X = body_q[b]
        hh = part_half_height[part]
        r = part_radius[part]
        ctr = wp.transform_point(X, wp.vec3(0.0, 0.0, part_offset_z[part]))
        ax = wp.transform_vector(X, wp.vec3(0.0, 0.0, 1.0))
        a = ctr - ax * hh
        e = ctr + ax * hh
        a2, e2, ok = clip_segment_to_slab(a, e, 0.0, robot_height)
        if ok == 0:
            continue
        # closest point of the clipped segment's xy projection to the robot axis
        sa = wp.vec2(a2[0], a2[1])
        se = wp.vec2(e2[0], e2[1])
        d = se - sa
        t = segment_param_2d(c_xy, sa, se)
        q = sa + d * t
        n2 = q - c_xy
        dist = wp.length(n2)
        pen = robot_radius + r - dist
        if pen <= 0.0 or dist < 1.0e-6:
            continue
        n = wp.vec3(n2[0] / dist, n2[1] / dist, 0.0)
        zc = a2[2] + (e2[2] - a2[2]) * t
        pc = wp.vec3(q[0], q[1], zc) - n * r          # contact point on the person's surface
        region = body_region(part, zc, knee_height, hip_height)
        k_body = region_stiffness[region]
        k_eff = 1.0 / (1.0 / k_body + 1.0 / bumper_stiffness)
        # relative normal velocity at the contact (person minus robot); closing speed = -v_n
        com_w = wp.transform_point(X, body_com[b])
        vb = wp.spatial_top(body_qd[b]) + wp.cross(wp.spatial_bottom(body_qd[b]), pc - com_w)
        v_n = wp.dot(vb - vr, n)
        fmag = wp.max(k_eff * pen - contact_damping * v_n, 0.0)
        f = n * fmag
        wp.atomic_add(body_f, b, wp.spatial_vector(f, wp.cross(pc - com_w, f)))
        com_r = wp.transform_point(Xr, body_com[rb])
        wp.atomic_add(body_f, rb, wp.spatial_vector(-f, wp.cross(pc - com_r, -f)))
        wp.atomic_add(robot_contact_force, w, wp.vec2(-f[0], -f[1]))
        f_person = f_person + fmag
        wp.atomic_add(world_impulse_Ns, w, fmag * dt)
        wp.atomic_max(region_peak_N, w, region, fmag)
        if fmag > best_f:
            best_f = fmag
            best_region = region
            cs = wp.cos(ryaw)
            sn = wp.sin(ryaw)
            best_dir = wp.vec2(cs * n[0] + sn * n[1], -sn * n[0] + cs * n[1])
    ped_force_now_N[w, p] = f_person
    if f_person > 0.0:
        ped_contact_substeps[w, p] = ped_contact_substeps[w, p] + 1
    if f_person > ped_peak_N[w, p]:
        ped_peak_N[w, p] = f_person
        ped_peak_region[w, p] = best_region
        ped_peak_dir_robot[w, p] = best_dir


@wp.func
def wall_contact_force(c: wp.vec2, v: wp.vec2, w: int, box_pose: wp.array2d(dtype=wp.vec3),
                       box_half: wp.array2d(dtype=wp.vec3), robot_radius: float, wall_stiffness: float,
                       wall_damping: float):
    """Total penalty force [N] of world w's static boxes on a robot disc at c moving at v.

    A function so that Warp's adjoint replays the loop's result (see ``peak_over_people``)."""
    ftot = wp.vec2(0.0, 0.0)
    for i in range(box_pose.shape[1]):
        h = box_half[w, i]
        if h[0] <= 0.0:
            continue
        bp = box_pose[w, i]
        cs = wp.cos(bp[2])
        sn = wp.sin(bp[2])
        d = c - wp.vec2(bp[0], bp[1])
        lx = cs * d[0] + sn * d[1]
        ly = -sn * d[0] + cs * d[1]
        qx = wp.clamp(lx, -h[0], h[0])
        qy = wp.clamp(ly, -h[1], h[1])
        ex = lx - qx
        ey = ly - qy
        dist = wp.sqrt(ex * ex + ey * ey)
        nl = wp.vec2(0.0, 0.0)
        pen = float(0.0)
        if dist > 1.0e-6:
            nl = wp.vec2(ex / dist, ey / dist)
            pen = robot_radius - dist
        else:  # centre inside the box: push out along the axis of least penetration
            px = h[0] - wp.abs(lx)
            py = h[1] - wp.abs(ly)
            if px < py:
                nl = wp.vec2(wp.sign(lx), 0.0)
                pen = robot_radius + px
            else:
                nl = wp.vec2(0.0, wp.sign(ly))
                pen = robot_radius + py
        if pen <= 0.0:
            continue
        n = wp.vec2(cs * nl[0] - sn * nl[1], sn * nl[0] + cs * nl[1])   # from wall to robot
        fmag = wp.max(wall_stiffness * pen - wall_damping * wp.dot(v, n), 0.0)
        ftot = ftot + n * fmag
    return ftot


@wp.kernel
def robot_wall_contact(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    robot_body: wp.array(dtype=wp.int32),
    box_pose: wp.array2d(dtype=wp.vec3),            # (N, B) cx, cy, yaw
    box_half: wp.array2d(dtype=wp.vec3),            # (N, B) hx, hy, hz; hx <= 0 marks an empty slot
    robot_radius: float,
    wall_stiffness: float,
    wall_damping: float,
    dt: float,
    body_f: wp.array(dtype=wp.spatial_vector),
    wall_peak_N: wp.array(dtype=float),
    wall_impulse_Ns: wp.array(dtype=float),
):
    """Robot against static boxes: a stiff, damped penalty contact (walls are not people)."""
    w = wp.tid()
    rb = robot_body[w]
    X = body_q[rb]
    c3 = wp.transform_get_translation(X)
    c = wp.vec2(c3[0], c3[1])
    v3 = wp.spatial_top(body_qd[rb])
    v = wp.vec2(v3[0], v3[1])
    ftot = wall_contact_force(c, v, w, box_pose, box_half, robot_radius, wall_stiffness, wall_damping)
    fm = wp.length(ftot)
    if fm > 0.0:
        wp.atomic_add(body_f, rb, wp.spatial_vector(wp.vec3(ftot[0], ftot[1], 0.0), wp.vec3(0.0, 0.0, 0.0)))
        wall_peak_N[w] = wp.max(wall_peak_N[w], fm)
        wall_impulse_Ns[w] = wall_impulse_Ns[w] + fm * dt


@wp.func
def peak_over_people(ped_peak_N: wp.array2d(dtype=float), ped_contact_substeps: wp.array2d(dtype=wp.int32), w: int):
    """(argmax person or -1, people in contact, max contact substeps) of world w.

    A function, not inline: Warp's adjoint does not replay a dynamic loop of the same function, so values
    carried out of it would read their initial values there; a function call's result is replayed."""
    best = float(0.0)
    bi = int(-1)
    cnt = int(0)
    sub = int(0)
    for p in range(ped_peak_N.shape[1]):
        f = ped_peak_N[w, p]
        if f > 0.0:
            cnt += 1
        sub = wp.max(sub, ped_contact_substeps[w, p])
        if f > best:
            best = f
            bi = p
    return bi, cnt, sub


@wp.kernel
def reduce_contacts_per_world(
    ped_peak_N: wp.array2d(dtype=float),
    ped_peak_region: wp.array2d(dtype=wp.int32),
    ped_peak_dir_robot: wp.array2d(dtype=wp.vec2),
    ped_contact_substeps: wp.array2d(dtype=wp.int32),
    pain_threshold_N: float,
    # outputs per world
    peak_force_N: wp.array(dtype=float),
    peak_ped: wp.array(dtype=wp.int32),
    peak_region: wp.array(dtype=wp.int32),
    peak_dir_robot: wp.array(dtype=wp.vec2),
    num_peds_in_contact: wp.array(dtype=wp.int32),
    contact_substeps_max: wp.array(dtype=wp.int32),
    force_ratio: wp.array(dtype=float),
):
    """One thread per world: the step's peak force over pedestrians and substeps, where and how many."""
    w = wp.tid()
    bi, cnt, sub = peak_over_people(ped_peak_N, ped_contact_substeps, w)
    # the peak is read again at its argmax (the same value): this load gives the max its (sub)gradient
    # under wp.Tape, which a value carried out of the loop would not get (see peak_over_people)
    peak = float(0.0)
    if bi >= 0:
        peak = ped_peak_N[w, bi]
    peak_force_N[w] = peak
    peak_ped[w] = bi
    num_peds_in_contact[w] = cnt
    contact_substeps_max[w] = sub
    force_ratio[w] = peak / pain_threshold_N
    if bi >= 0:
        peak_region[w] = ped_peak_region[w, bi]
        peak_dir_robot[w] = ped_peak_dir_robot[w, bi]
    else:
        peak_region[w] = -1
        peak_dir_robot[w] = wp.vec2(0.0, 0.0)


# --------------------------------------------------------------------------------------------------
# Differentiable peak (wp.Tape): a smooth maximum
# --------------------------------------------------------------------------------------------------
# The step's peak force is a max over pedestrians and substeps (``robot_person_contact`` keeps a running
# max in place, ``reduce_contacts_per_world`` takes the argmax): piecewise, with a gradient only at the
# argmax and none through the running max. For gradients over a horizon we keep every substep's force
# (``ped_force_now_N`` of each substep in its own slice of a (K, N, P) array) and take the Boltzmann
# (softmax-weighted) mean
#     peak_T = sum f w / sum w,   w = exp((f - m) / T),     mean f <= peak_T <= max f,
# with m the hard max (a constant shift that cancels; it only keeps exp from overflowing) and T [N] the
# temperature: small T follows the hard max closely (peak_T -> max f as T -> 0), larger T spreads the
# gradient over the near-peak contacts. Unlike log-sum-exp it reads 0 when nothing touches (log-sum-exp
# would read T log(K P) there, 15 N for one control step of 48 people at T = 2 N).


@wp.kernel
def soft_peak_accumulate(
    ped_force_N: wp.array3d(dtype=float),         # (K, N, P) per-substep force on each person
    shift_N: wp.array(dtype=float),               # (N,) m: the hard max (constant, no gradient)
    temperature_N: float,
    weight_sum: wp.array(dtype=float),            # (N,) out: sum of w, zeroed by the caller
    weighted_force_sum: wp.array(dtype=float),    # (N,) out: sum of f w, zeroed by the caller
):
    k, w, p = wp.tid()
    f = ped_force_N[k, w, p]
    e = wp.exp((f - shift_N[w]) / temperature_N)
    wp.atomic_add(weight_sum, w, e)
    wp.atomic_add(weighted_force_sum, w, f * e)


@wp.kernel
def soft_peak_finish(
    weight_sum: wp.array(dtype=float),
    weighted_force_sum: wp.array(dtype=float),
    pain_threshold_N: float,
    soft_peak_N: wp.array(dtype=float),           # (N,) out
    soft_force_ratio: wp.array(dtype=float),      # (N,) out: soft peak / pain threshold
):
    w = wp.tid()
    f = weighted_force_sum[w] / weight_sum[w]
    soft_peak_N[w] = f
    soft_force_ratio[w] = f / pain_threshold_N
