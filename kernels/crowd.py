"""Social force crowd (Helbing & Molnar 1995, Phys. Rev. E 51:4282; body terms of Helbing, Farkas &
Vicsek 2000, Nature 407:487) with an anticipatory time-to-collision term (Karamouzas, Skinner & Guy 2014,
Phys. Rev. Lett. 113:238701) as Warp kernels, one thread per pedestrian.

Each pedestrian i with desired speed v0_i toward its goal feels
    f_i = m (v0_i e_i - v_i) / tau                                          (drive)
        + sum_j [A exp((r_ij - d_ij) / B) + k g(r_ij - d_ij)] n_ij w(phi_ij)  (other people: body repulsion)
        + sum_j m k_T / tau_ij^2 exp(-tau_ij / tau0) (2 / tau_ij + 1 / tau0) grad tau_ij   (anticipation)
        + sum_W [A_w exp((r_i - d_iW) / B_w) + k g(r_i - d_iW)] n_iW        (walls, pillars, benches)
        + A_r exp((r_i + R - d_ir) / B_r) n_ir w(phi_ir)                    (the robot; not if inattentive)
with g(x) = max(x, 0), the anisotropy w(phi) = lambda + (1 - lambda) (1 + cos phi) / 2 and tau_ij the time
until i and j touch if both keep their velocities (closing pairs only; k_T = 1.5 m^2/s^2, tau0 = 3 s as
fitted by Karamouzas et al.). The anticipation term makes walkers step aside early for oncoming people
instead of braking into them.
Walkers keep to the right half of their stream axis (lanes, see ``update_goals``; ``crowd.traffic_side``
mirrors them to the left, or draws the side per episode); without lanes and
anticipation the circular force alone jams a bidirectional corridor from about 1 p/m^2 on.
The force acts on the torso body through ``State.body_f``; legs follow through the soft hips, and bodies
touch through the physics (Newton's contacts between people and walls; our compliant contact with the robot).
Standing pedestrians (waiting, as on a platform) hold an anchor: their desired velocity is
min(v0, |anchor - x| / tau) toward it, so a push displaces them and they step back; they keep their facing.
Calibration: tests/test_crowd.py checks the mean walking speed against Weidmann's (1993) fundamental
diagram (within 20 % at 0.5, 1.0, 1.6 p/m^2); benchmarks/fundamental_diagram.py plots 0.25 to 2.0 p/m^2.
"""

import warp as wp

from kernels.geometry import closest_point_obb_2d, signed_distance_obb_2d, wrap_angle, yaw_of

FLAG_STANDING = wp.constant(1)
FLAG_INATTENTIVE = wp.constant(2)

# Anticipatory (time-to-collision) interaction of Karamouzas, Skinner & Guy (2014), "Universal power law
# governing pedestrian interactions", PRL 113:238701: E(tau) = k / tau^2 exp(-tau / tau0), fitted to
# pedestrian trajectory data with k = 1.5 m^2/s^2 (per unit mass) and tau0 = 3 s.
TTC_STRENGTH_M2_PER_S2 = wp.constant(1.5)
TTC_HORIZON_S = wp.constant(3.0)
TTC_RANGE_M = wp.constant(6.0)              # neighbours further away are ignored (tau >> tau0 at walking speed)
TTC_MAX_ACCEL_MPS2 = wp.constant(5.0)       # per pair; keeps grazing encounters (tau, sqrt(disc) -> 0) finite
# Lanes: walkers keep to the right half of their corridor (right-hand traffic; bidirectional flows
# self-organise into lanes, Helbing & Molnar 1995, and a right-side preference in avoidance is measured by
# Moussaid et al. 2009, Proc. R. Soc. B 276:2755). They steer for a point this far ahead on their lane.
LANE_LOOKAHEAD_M = wp.constant(3.0)
LANE_MIN_OFFSET_M = wp.constant(0.3)        # lanes keep this far right of the axis (no one walks the centre line)
PED_FOOTPRINT_RADIUS_M = 0.2                # a person's social-force disc (torso 0.17 m; hips + legs span 0.17 m)
TORSO_YAW_KP_NM_PER_RAD = 20.0              # walkers turn the torso to their walking direction (PD on yaw)
TORSO_YAW_KD_NMS_PER_RAD = 5.0


@wp.func
def time_to_collision_force(x: wp.vec2, v: wp.vec2, radius_sum: float, k: float, tau0: float):
    """Anticipatory force per unit mass on i (Karamouzas, Skinner & Guy 2014, PRL 113:238701).

    x = x_i - x_j, v = v_i - v_j; tau is the time until the two discs of radius sum R touch if both keep
    their velocities; E(tau) = k / tau^2 exp(-tau / tau0) and f = -grad_x E. Zero when not closing or overlapping.
    """
    a = wp.dot(v, v)
    b = wp.dot(x, v)
    c = wp.dot(x, x) - radius_sum * radius_sum
    disc = b * b - a * c
    if b >= 0.0 or c <= 0.0 or disc <= 0.0 or a < 1.0e-8:
        return wp.vec2(0.0, 0.0)
    sd = wp.sqrt(disc)
    tau = (-b - sd) / a
    if tau <= 0.0:
        return wp.vec2(0.0, 0.0)
    tau = wp.max(tau, 0.05)
    mag = k * wp.exp(-tau / tau0) / (tau * tau) * (2.0 / tau + 1.0 / tau0)
    f = (x + v * tau) * (mag / wp.max(sd, 0.05))
    fm = wp.length(f)
    if fm > TTC_MAX_ACCEL_MPS2:
        f = f * (TTC_MAX_ACCEL_MPS2 / fm)
    return f


@wp.func
def anisotropy(lam: float, e: wp.vec2, n_from_other: wp.vec2):
    cos_phi = -wp.dot(e, n_from_other)
    return lam + (1.0 - lam) * 0.5 * (1.0 + cos_phi)


@wp.struct
class SocialForceParams:
    """The crowd model's constants (``CrowdConfig`` fields of the same names; ``params_from_config`` fills
    it). tau, A and B are passed beside it: ``social_force_fit`` reads those three from an array."""
    ped_mass_kg: float
    ped_radius_m: float                 # footprint disc of a person
    robot_radius_m: float
    relaxation_time_s: float            # tau
    repulsion_strength_N: float         # A, person-person
    repulsion_range_m: float            # B
    body_force_N_per_m: float           # k, body compression (people and walls)
    wall_repulsion_strength_N: float
    wall_repulsion_range_m: float
    robot_repulsion_strength_N: float   # 0 acts as "the robot is not seen"
    robot_repulsion_range_m: float
    anisotropy: float                   # lambda: weight of what is behind
    max_drive_force_N: float            # cap of the planar force
    torso_yaw_kp: float                 # [N m / rad] turn the torso to the walking direction
    torso_yaw_kd: float                 # [N m s / rad]


def params_from_config(crowd, ped_mass_kg: float, robot_radius_m: float) -> SocialForceParams:
    """The kernels' constants from a ``warpcrowd.config.CrowdConfig`` (the one place they are gathered)."""
    p = SocialForceParams()
    for name in SocialForceParams.vars:               # every field named as a CrowdConfig field is copied
        if hasattr(crowd, name):
            setattr(p, name, float(getattr(crowd, name)))
    p.ped_mass_kg = ped_mass_kg
    p.ped_radius_m = PED_FOOTPRINT_RADIUS_M
    p.robot_radius_m = robot_radius_m
    p.torso_yaw_kp = TORSO_YAW_KP_NM_PER_RAD
    p.torso_yaw_kd = TORSO_YAW_KD_NMS_PER_RAD
    return p


@wp.func
def social_force_uncapped(
    w: int,
    i: int,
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
    p: SocialForceParams,
    tau: float,
    A: float,
    B: float,
):
    """Social-force wrench on pedestrian i of world w before the force cap (zero if the slot is inactive).

    The cap is applied by the caller (``cap_planar_force``): in Warp's adjoint a value carried out of a
    dynamic loop is not replayed inside the same function, but the result of a function call is."""
    if ped_active[w, i] == 0:
        return wp.spatial_vector()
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
    f = (e * v0 - vi) * (p.ped_mass_kg / tau)
    # other people
    for j in range(ped_active.shape[1]):
        if j == i or ped_active[w, j] == 0:
            continue
        bj = ped_first_body[w, j]
        pj = wp.transform_get_translation(body_q[bj])
        dvec = xi - wp.vec2(pj[0], pj[1])
        d = wp.length(dvec)
        if d > TTC_RANGE_M or d < 1.0e-6:
            continue
        vj3 = wp.spatial_top(body_qd[bj])
        f = f + time_to_collision_force(dvec, vi - wp.vec2(vj3[0], vj3[1]), 2.0 * p.ped_radius_m,
                                        TTC_STRENGTH_M2_PER_S2, TTC_HORIZON_S) * p.ped_mass_kg
        if d > 3.0:
            continue
        n = dvec / d
        overlap = 2.0 * p.ped_radius_m - d
        mag = A * wp.exp(overlap / B) + p.body_force_N_per_m * wp.max(overlap, 0.0)
        f = f + n * (mag * anisotropy(p.anisotropy, e, n))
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
        overlap = p.ped_radius_m - sd
        mag = (p.wall_repulsion_strength_N * wp.exp(overlap / p.wall_repulsion_range_m)
               + p.body_force_N_per_m * wp.max(overlap, 0.0))
        f = f + n * mag
    # the robot
    if (flags & FLAG_INATTENTIVE) == 0:
        pr = wp.transform_get_translation(body_q[robot_body[w]])
        dvec = xi - wp.vec2(pr[0], pr[1])
        d = wp.length(dvec)
        if d > 1.0e-6 and d < 4.0:
            n = dvec / d
            gap = p.ped_radius_m + p.robot_radius_m - d
            push = p.robot_repulsion_strength_N * wp.exp(gap / p.robot_repulsion_range_m)
            f = f + n * (push * anisotropy(p.anisotropy, e, n))
    # walkers turn to face the walking direction (matters for where the legs are); standing people keep
    # their facing: one pushed aside does not turn round to face where it is pushed (only damped yaw)
    yaw = yaw_of(wp.transform_get_rotation(Xi))
    heading = yaw
    if (flags & FLAG_STANDING) == 0:
        if wp.length(vi) > 0.2:
            heading = wp.atan2(vi[1], vi[0])
        elif dg > 0.3:
            heading = wp.atan2(e[1], e[0])
    omega = wp.spatial_bottom(body_qd[bi])[2]
    tz = p.torso_yaw_kp * wrap_angle(heading - yaw) - p.torso_yaw_kd * omega
    return wp.spatial_vector(wp.vec3(f[0], f[1], 0.0), wp.vec3(0.0, 0.0, tz))


@wp.func
def cap_planar_force(wrench: wp.spatial_vector, max_force: float):
    """Limit the planar force of a wrench to ``max_force`` [N] (keeps its direction and the torque)."""
    f = wp.vec2(wrench[0], wrench[1])
    fm = wp.length(f)
    if fm > max_force:
        f = f * (max_force / fm)
    return wp.spatial_vector(wp.vec3(f[0], f[1], 0.0), wp.spatial_bottom(wrench))


@wp.func
def social_force_wrench(
    w: int,
    i: int,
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
    p: SocialForceParams,
    tau: float,
    A: float,
    B: float,
):
    """Social-force wrench on pedestrian i of world w, planar force capped at ``p.max_drive_force_N`` [N]."""
    return cap_planar_force(social_force_uncapped(
        w, i, body_q, body_qd, ped_first_body, ped_active, ped_flags, ped_goal, ped_desired_speed, robot_body,
        box_pose, box_half, p, tau, A, B), p.max_drive_force_N)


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
    p: SocialForceParams,
    ped_drive: wp.array2d(dtype=wp.spatial_vector),  # out: wrench on the torso, applied every substep
):
    w, i = wp.tid()
    ped_drive[w, i] = social_force_wrench(
        w, i, body_q, body_qd, ped_first_body, ped_active, ped_flags, ped_goal, ped_desired_speed, robot_body,
        box_pose, box_half, p, p.relaxation_time_s, p.repulsion_strength_N, p.repulsion_range_m)


@wp.kernel
def social_force_fit(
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
    fit_params: wp.array(dtype=float),              # (3,) relaxation time tau [s], A [N], B [m]
    p: SocialForceParams,                           # its tau, A and B are not read
    ped_drive: wp.array2d(dtype=wp.spatial_vector),
):
    """``social_force`` with tau, A and B read from an array, so that wp.Tape gives their gradients
    (a kernel's scalar and struct arguments get no adjoint); the same function computes the force."""
    w, i = wp.tid()
    ped_drive[w, i] = social_force_wrench(
        w, i, body_q, body_qd, ped_first_body, ped_active, ped_flags, ped_goal, ped_desired_speed, robot_body,
        box_pose, box_half, p, fit_params[0], fit_params[1], fit_params[2])


@wp.kernel
def apply_ped_drive(
    ped_first_body: wp.array2d(dtype=wp.int32),
    ped_drive: wp.array2d(dtype=wp.spatial_vector),
    body_f: wp.array(dtype=wp.spatial_vector),
):
    """Hold the 100 Hz social-force wrench over the substeps of one physics step."""
    w, i = wp.tid()
    # atomic_add rather than an in-place body_f[b] = body_f[b] + ...: same sum, correct adjoint (wp.Tape)
    wp.atomic_add(body_f, ped_first_body[w, i], ped_drive[w, i])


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
    ped_lateral: wp.array2d(dtype=float),           # out: the walker's lane, lateral offset from the axis [m]
    ped_direction: wp.array2d(dtype=wp.int32),      # +1: toward (x1, y1); -1: toward (x0, y0)
    reached_radius: float,
    world_lane_side: wp.array(dtype=float),         # per world: +1 keep right (right-hand traffic); -1 keep left
    ped_goal: wp.array2d(dtype=wp.vec2),
):
    """Walkers keep to the right half of their stream (a world whose lane side is -1, drawn at its reset from
    ``crowd.traffic_side``: the left half, and "right" reads "left" throughout): their lane is their current lateral offset if that is
    on their right (at least ``LANE_MIN_OFFSET_M`` from the axis), else its mirror image; they head for a
    point ``LANE_LOOKAHEAD_M`` ahead on their lane (straight across first when on the wrong side), and turn
    round when they get within ``reached_radius`` of the end of the axis: a U-turn into the other lane, so
    the two streams circulate as on a racetrack instead of meeting head-on."""
    w, i = wp.tid()
    if ped_active[w, i] == 0 or (ped_flags[w, i] & FLAG_STANDING) != 0:
        return
    p = wp.transform_get_translation(body_q[ped_first_body[w, i]])
    x = wp.vec2(p[0], p[1])
    axis = ped_stream[w, i]
    a = wp.vec2(axis[0], axis[1])
    ab = wp.vec2(axis[2], axis[3]) - a
    length = wp.length(ab)
    t = ab / wp.max(length, 1.0e-6)
    nrm = wp.vec2(-t[1], t[0])
    s = wp.dot(x - a, t)
    lateral = wp.dot(x - a, nrm)
    d = ped_direction[w, i]
    end_s = length
    if d < 0:
        end_s = 0.0
    if wp.abs(end_s - s) <= wp.min(reached_radius, 0.3 * length):    # short axes: no flip-flopping
        d = -d
        ped_direction[w, i] = d
    # the right of a walker heading +t is -nrm: its lane has the sign of -d (of +d when keeping left)
    lane = -float(d) * world_lane_side[w] * wp.max(wp.abs(lateral), LANE_MIN_OFFSET_M)
    ped_lateral[w, i] = lane
    ahead = wp.clamp(s + float(d) * LANE_LOOKAHEAD_M, 0.0, length)
    if lateral * lane < 0.0:
        ahead = s        # on the wrong side (just turned round, or spawned there): step across first
    ped_goal[w, i] = a + t * ahead + nrm * lane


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
