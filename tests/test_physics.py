"""Worlds and contact physics of CrowdWorld on the CPU: several hallways in one model, soft pedestrians,
the compliant robot-person contact (steady push, impacts, dt convergence against the closed form), the
contact reduction against an independent numpy implementation, and bad input.

Units: m, s, kg, N. Numbers that the checks rest on:
  * robot drive saturates at F = m_robot * a_max (40 kg * 1.5 m/s^2 = 60 N, RobotConfig);
  * a standing pedestrian is held at its anchor by the social drive m (min(v0, |dx| / tau) e - v) / tau,
    i.e. a spring k = m / tau^2 (75 / 0.5^2 = 300 N/m) with damping m / tau, below |dx| = v0 tau;
  * the robot-person contact is a spring k_eff = 1 / (1 / k_body + 1 / k_bumper) (ISO/TS 15066:2016
    Table A.2 body region in series with the bumper foam), so an undamped impact at closing speed v
    between masses m1, m2 peaks at F = v sqrt(k_eff mu), mu = m1 m2 / (m1 + m2).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

wp.config.enable_backward = False
wp.config.log_level = wp.LOG_WARNING

import newton  # noqa: E402

import physics_fixtures as F  # noqa: E402
from kernels import contact as kcontact  # noqa: E402
from kernels import control as kcontrol  # noqa: E402
from warpcrowd.config import ConfigError, CrowdConfig, PedestrianBodyConfig, RobotConfig  # noqa: E402
from warpcrowd.world import PedestrianGeometry  # noqa: E402

DEV = F.DEV
LEG_IN_LINE_YAW = math.pi / 2   # a pedestrian turned 90 deg has its two legs one behind the other along x


def near_leg_contact_x(world, yaw: float) -> float:
    """Robot centre x [m] at which a robot moving along +x first touches a pedestrian standing at x = 0."""
    r = world.cfg.robot.radius_m + world.geom.leg_radius
    off = world.cfg.pedestrian.hip_offset_m
    if abs(math.sin(yaw)) > 0.5:             # legs in line: the near leg sits at x = -off
        return -off - r
    return -math.sqrt(r * r - off * off)     # legs side by side at y = +-off


def with_substep_hook(world, hook):
    """Call ``hook(state)`` after the world's own per-substep forces (test instrumentation only)."""
    orig = world._substep_forces

    def patched(s):
        orig(s)
        hook(s)

    world._substep_forces = patched
    return orig


# ------------------------------------------------------------------------------------------------------
# 1. four hallways in one model
# ------------------------------------------------------------------------------------------------------
def test_four_hallways_step_without_nan_upright_and_inside_walls():
    widths, length = (2.0, 2.6, 3.2, 4.0), 6.0
    layouts = [F.corridor_layout(wd, length) for wd in widths]
    cfg = F.make_config(4, crowd=dict(max_pedestrians=8, density_ppm2=1.0, standing_fraction=0.25))
    world = F.make_world(cfg, layouts, F.straight_episodes(4, start_xy=(-2.4, 0.0), goal_xy=(2.4, 0.0)))
    world.reset_all()
    assert list(world.world_layout.numpy()) == [0, 1, 2, 3]
    assert list(world.world_num_peds.numpy()) == [8, 8, 8, 8]
    act = F.actions_for_speed(world, 0.6)
    wi, torsos = F.active_torsos(world)
    half_w = np.asarray(widths)[wi] / 2
    steps = 10                                  # 10 control steps = 100 physics steps = 400 substeps
    max_tilt, max_out, speeds = 0.0, -1.0, []
    for _ in range(steps):
        world.step(act)
        q, qd = F.body_arrays(world)
        assert np.isfinite(q).all() and np.isfinite(qd).all()
        assert not world.bad_world.numpy().any()
        max_tilt = max(max_tilt, float(F.tilt_deg(q[torsos]).max()))
        for k, tb in enumerate(torsos):          # every capsule's surface inside the walls (2 cm slack)
            seg, rad = F.capsule_segments(world, q, int(tb))
            out_y = np.abs(seg[:, :, 1]).max(axis=1) + rad - half_w[k]
            out_x = np.abs(seg[:, :, 0]).max(axis=1) + rad - length / 2
            max_out = max(max_out, float(out_y.max()), float(out_x.max()))
        speeds.append(np.linalg.norm(qd[torsos, :2], axis=1).mean())
    assert world.blowup_count.numpy()[0] == 0
    assert max_tilt < 30.0, f"a pedestrian tilted {max_tilt:.1f} deg"
    assert max_out < 0.02, f"a body part is {max_out:.3f} m beyond a wall"
    assert np.allclose(q[torsos, 2], world.cfg.pedestrian.hip_height_m, atol=1e-3)   # planar roots hold
    rq = q[world.robot_body.numpy()]
    assert np.all(np.abs(rq[:, 1]) + world.cfg.robot.radius_m < np.asarray(widths) / 2 + 0.02)
    assert speeds[-1] > 0.3, "the crowd should be walking"


# ------------------------------------------------------------------------------------------------------
# 2. soft pedestrian pushed and released
# ------------------------------------------------------------------------------------------------------
@wp.kernel
def _push_at_point(body_q: wp.array(dtype=wp.transform), body_com: wp.array(dtype=wp.vec3),
                   bodies: wp.array(dtype=wp.int32), force: wp.array(dtype=wp.vec3), local_point: wp.vec3,
                   body_f: wp.array(dtype=wp.spatial_vector)):
    i = wp.tid()
    b = bodies[i]
    X = body_q[b]
    p = wp.transform_point(X, local_point)
    c = wp.transform_point(X, body_com[b])
    f = force[i]
    body_f[b] = body_f[b] + wp.spatial_vector(f, wp.cross(p - c, f))


def _angle_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Angle [deg] between the z axes of two sets of bodies (..., 7)."""
    z = np.array([0.0, 0.0, 1.0])
    za = F.quat_rotate_np(q_a[..., 3:7], np.broadcast_to(z, q_a[..., :3].shape))
    zb = F.quat_rotate_np(q_b[..., 3:7], np.broadcast_to(z, q_b[..., :3].shape))
    return np.degrees(np.arccos(np.clip((za * zb).sum(axis=-1), -1.0, 1.0)))


def test_pushed_pedestrian_bends_and_recovers_stiffer_moves_less():
    """A standing pedestrian's leg is pushed sideways (80 N at knee height) for 1.5 s, then released for
    1.5 s. World 0: default soft joints (hips 400 N m/rad: ~0.4 m x 80 N -> ~5 deg); world 1: lean and hip
    joints 10x stiffer (damping sqrt(10)x). Hip angle = angle between leg and torso axes."""
    lay = F.corridor_layout(4.0, 6.0)
    cfg = F.make_config(2, crowd=dict(max_pedestrians=1, density_ppm2=1.0, standing_fraction=1.0,
                                      inattentive_fraction=1.0))
    world = F.make_world(cfg, [lay], F.straight_episodes(1, start_xy=(-2.5, -1.5), goal_xy=(2.5, -1.5)))
    world.reset_all()
    for w in range(2):
        F.place_pedestrian(world, w, 0, (0.0, 0.0), yaw=0.0, inattentive=True)
    # stiffen world 1's pedestrian joints (root lean dofs and both hips)
    m = world.model
    jws = m.joint_world_start.numpy()
    qds = m.joint_qd_start.numpy()
    ke, kd = m.joint_target_ke.numpy(), m.joint_target_kd.numpy()
    dofs = np.arange(qds[jws[1]], qds[jws[2]])
    ke[dofs] *= 10.0
    kd[dofs] *= math.sqrt(10.0)
    m.joint_target_ke.assign(ke)
    m.joint_target_kd.assign(kd)

    torso = world.ped_first_body.numpy()[:, 0].astype(np.int32)
    leg = torso + 2                                   # the left leg (+y side)
    knee_local_z = world.geom.knee_height - cfg.pedestrian.hip_height_m   # leg body origin is at the hip
    force = wp.array(np.tile(np.array([0.0, 80.0, 0.0], np.float32), (2, 1)), dtype=wp.vec3, device=DEV)
    bodies = wp.array(leg, dtype=wp.int32, device=DEV)

    def hook(s):
        wp.launch(_push_at_point, dim=2, device=DEV, inputs=[s.body_q, m.body_com, bodies, force,
                                                             wp.vec3(0.0, 0.0, knee_local_z)], outputs=[s.body_f])

    with_substep_hook(world, hook)
    world.set_actions(F.actions_for_speed(world, 0.0))
    hip, disp, lean = [], [], []
    for k in range(30):
        if k == 15:
            force.zero_()
        world.simulate()
        q, _ = F.body_arrays(world)
        hip.append(_angle_deg(q[leg], q[torso]))
        disp.append(np.linalg.norm(q[torso, :2], axis=1))
        lean.append(F.tilt_deg(q[torso]))
    hip, disp, lean = np.array(hip), np.array(disp), np.array(lean)
    hip_push, disp_push = hip[10:15].max(axis=0), disp[10:15].max(axis=0)
    # pushed: the hip bends and the person is displaced (anchor spring 300 N/m -> ~0.27 m)
    assert hip_push[0] > 1.0 and disp_push[0] > 0.1, (hip_push, disp_push)
    # released: back toward its posture and its anchor
    assert np.all(hip[-1] < 0.5 * hip_push), (hip[-1], hip_push)
    assert np.all(disp[-1] < 0.5 * disp_push), (disp[-1], disp_push)
    # the joints are soft: ten times stiffer joints bend much less under the same push
    assert hip_push[1] < 0.3 * hip_push[0], hip_push
    assert lean.max() < 30.0 and hip.max() < np.degrees(cfg.pedestrian.hip_limit_rad) + 1.0


# ------------------------------------------------------------------------------------------------------
# 3. steady push reads the drive force
# ------------------------------------------------------------------------------------------------------
def test_robot_pressing_standing_pedestrian_reads_drive_force():
    """Steady state: the robot is stalled, its drive saturated at F = m a_max (60 N); nothing else acts on
    it (planar root, no floor friction), so the net contact force on the person is F, and the person's
    anchor spring (k = m / tau^2) holds it F / k (0.2 m) from its anchor.

    The person faces the robot, legs side by side (a stable configuration: a yaw brings one leg closer and
    the extra force on it turns the person back). Both legs touch; ``ped_force_now_N`` is the sum of the
    two contact magnitudes, i.e. F / cos(theta) with theta the angle of the contact normals to the push
    (~16 deg, +4 %); the test checks both the 10 % band around F and that exact relation."""
    lay = F.corridor_layout(4.0, 6.0)
    cfg = F.make_config(1, crowd=dict(max_pedestrians=1, density_ppm2=1.0, standing_fraction=1.0,
                                      inattentive_fraction=1.0))
    world = F.make_world(cfg, [lay], F.straight_episodes(1, start_xy=(-2.5, -1.5), goal_xy=(2.5, -1.5)))
    world.reset_all()
    F.place_pedestrian(world, 0, 0, (0.0, 0.0), yaw=math.pi, inattentive=True)
    F.place_robot(world, 0, (near_leg_contact_x(world, math.pi) - 0.01, 0.0))
    f_drive = world.robot_mass * cfg.robot.max_accel_mps2
    k_anchor = world.ped_mass / cfg.crowd.relaxation_time_s**2
    act = F.actions_for_speed(world, 0.6)
    now, peak = [], []
    for _ in range(50):
        world.step(act)
        now.append(float(world.ped_force_now_N.numpy()[0, 0]))
        peak.append(float(world.peak_force_N.numpy()[0]))
    q, qd = F.body_arrays(world)
    rb, tb = int(world.robot_body.numpy()[0]), int(world.ped_first_body.numpy()[0, 0])
    assert abs(qd[rb, 0]) < 0.05, f"robot should be stalled against the person, v = {qd[rb, 0]:.3f} m/s"
    steady = float(np.mean(now[-10:]))
    assert abs(steady - f_drive) < 0.10 * f_drive, (steady, f_drive)
    assert abs(peak[-1] - f_drive) < 0.10 * f_drive, (peak[-1], f_drive)
    # the reading is the sum of the two legs' contact magnitudes: F / cos(theta)
    seg, _ = F.capsule_segments(world, q, tb)
    low = seg[1:, 0, :2]                                  # lower ends of both leg axes (inside the slab)
    n = (low - q[rb, :2]) / np.linalg.norm(low - q[rb, :2], axis=1, keepdims=True)
    cos_theta = float(np.abs(n[:, 0]).mean())
    assert abs(steady - f_drive / cos_theta) < 0.03 * f_drive, (steady, f_drive / cos_theta)
    disp = float(q[tb, 0])
    assert abs(disp - f_drive / k_anchor) < 0.2 * f_drive / k_anchor, (disp, f_drive / k_anchor)


def test_contact_admittance_settles_push_at_loop_force():
    """With the drive's contact yield a (``robot.contact_admittance_mps_per_N``) the same stalled push reads
    the P-loop's own balance instead of the 60 N limit: the drive's force m kp (v_d - a F) equals the contact
    force F, so F = m kp v_d / (1 + m kp a) (40 kg, kp 8/s, v_d 0.6 m/s, a 0.02 m/s/N: 25.9 N)."""
    a = 0.02
    lay = F.corridor_layout(4.0, 6.0)
    cfg = F.make_config(1, crowd=dict(max_pedestrians=1, density_ppm2=1.0, standing_fraction=1.0,
                                      inattentive_fraction=1.0), robot=dict(contact_admittance_mps_per_N=a))
    world = F.make_world(cfg, [lay], F.straight_episodes(1, start_xy=(-2.5, -1.5), goal_xy=(2.5, -1.5)))
    world.reset_all()
    F.place_pedestrian(world, 0, 0, (0.0, 0.0), yaw=math.pi, inattentive=True)
    F.place_robot(world, 0, (near_leg_contact_x(world, math.pi) - 0.01, 0.0))
    act = F.actions_for_speed(world, 0.6)
    push = []
    for _ in range(60):
        world.step(act)
        push.append(-float(world.robot_contact_force_N.numpy()[0, 0]))   # people's force on the robot, -x
    m_kp = world.robot_mass * cfg.robot.velocity_kp_per_s
    expected = m_kp * 0.6 / (1.0 + m_kp * a)
    steady = float(np.mean(push[-10:]))
    assert abs(steady - expected) < 0.05 * expected, (steady, expected)
    assert steady < 0.5 * world.robot_mass * cfg.robot.max_accel_mps2    # well inside the drive's limit


def _drive_impact_reference(v_robot, v_leg, m_r, m_l, gap, k_eff, rc, admittance, dt, duration_s):
    """Peak [N] of the same 1-D encounter integrated in numpy: robot and leg on a line, the contact spring
    k_eff, the robot's saturated P drive (command 0 m/s, or v_robot if moving) with the contact yield reading
    the previous substep's force; semi-implicit Euler like the solver."""
    xr, vr, xl, vl = 0.0, v_robot, gap, v_leg
    f_prev, peak = 0.0, 0.0
    for _ in range(int(round(duration_s / dt))):
        v_ref = float(np.clip(v_robot - admittance * f_prev, -rc.max_speed_mps, rc.max_speed_mps))
        acc = float(np.clip(rc.velocity_kp_per_s * (v_ref - vr), -rc.max_accel_mps2, rc.max_accel_mps2))
        f = max(k_eff * (xr - xl), 0.0)             # penetration = robot front past the leg's surface
        vr += (-f + m_r * acc) / m_r * dt
        vl += f / m_l * dt
        xr += vr * dt
        xl += vl * dt
        f_prev, peak = f, max(peak, f)
    return peak


def test_contact_admittance_lowers_impact_peaks_as_a_1d_model_predicts():
    """A person (whole body mass on the hit leg) walks into a robot told to stand still, and a robot drives
    into a still person, with and without the drive's contact yield. The Warp run (robot drive kernel with its
    sensed-force input, compliant contact, XPBD on planar joints) matches an independent 1-D integration of
    the same law, and the yield takes a fifth or more off every peak: the drive pushes the robot out of the
    impact with its 60 N instead of holding its command against it."""
    pc, rc = PedestrianBodyConfig(), RobotConfig()
    cases = [(0.0, pc.mass_kg), (0.74, pc.mass_kg)]        # (robot speed; leg mass), leg speeds below
    v_legs = (-0.78, 0.0)
    k_eff = 1.0 / (1.0 / kcontact.REGION_STIFFNESS_N_PER_M[0] + 1.0 / rc.bumper_stiffness_N_per_m)
    dt = F.make_config(1, physics=dict(substeps=8)).physics.dt_substep_s
    peaks = {}
    for adm in (0.0, 0.01):
        peaks[adm], _, masses = _impact_peaks(cases, substeps=8, duration_s=0.8, leg_speeds=v_legs, admittance=adm)
        m_r = float(masses[0])
        for k, ((v, m_l), vl) in enumerate(zip(cases, v_legs)):
            ref = _drive_impact_reference(v, vl, m_r, m_l, 0.01, k_eff, rc, adm, dt, 0.8)
            assert abs(peaks[adm][k] - ref) < 0.03 * ref, (adm, k, peaks[adm][k], ref)
    assert np.all(peaks[0.01] < 0.8 * peaks[0.0]), peaks


# ------------------------------------------------------------------------------------------------------
# 4. impact peak grows with speed
# ------------------------------------------------------------------------------------------------------
def test_impact_peak_grows_with_speed_and_is_zero_when_away():
    speeds = (0.0, 0.3, 0.6, 1.0)
    lay = F.corridor_layout(4.0, 6.0)
    cfg = F.make_config(len(speeds), crowd=dict(max_pedestrians=1, density_ppm2=1.0, standing_fraction=1.0,
                                                inattentive_fraction=1.0))
    world = F.make_world(cfg, [lay], F.straight_episodes(1, start_xy=(-2.5, -1.5), goal_xy=(2.5, -1.5)))
    world.reset_all()
    x_touch = near_leg_contact_x(world, LEG_IN_LINE_YAW)
    for w, v in enumerate(speeds):
        F.place_pedestrian(world, w, 0, (0.0, 0.0), yaw=LEG_IN_LINE_YAW, inattentive=True)
        x0 = x_touch - 0.02 if v > 0 else x_touch - 1.0        # world 0 parks 1 m away and holds still
        F.place_robot(world, w, (x0, 0.0), vel_xy=(v, 0.0))
    act = F.actions_for_speed(world, np.array(speeds))
    peaks = np.zeros(len(speeds))
    for _ in range(8):
        world.step(act)
        peaks = np.maximum(peaks, world.peak_force_N.numpy())
    assert peaks[0] == 0.0
    assert world.num_peds_in_contact.numpy()[0] == 0
    assert np.all(np.diff(peaks) > 0), peaks
    # roughly proportional to the impact speed, and bracketed by the closed form v sqrt(k_eff mu) with the
    # hit leg alone (16.1 % of the body, Winter 2009) and with the whole body as the struck mass (plus, at
    # most, the 60 N drive that keeps pushing during the impact)
    per_speed = peaks[1:] / np.array(speeds[1:])
    assert per_speed.max() < 1.15 * per_speed.min(), per_speed
    k_eff = 1.0 / (1.0 / kcontact.REGION_STIFFNESS_N_PER_M[0] + 1.0 / cfg.robot.bumper_stiffness_N_per_m)
    m_r, m_p = world.robot_mass, world.ped_mass
    for v, pk in zip(speeds[1:], peaks[1:]):
        lo = v * math.sqrt(k_eff * m_r * 0.161 * m_p / (m_r + 0.161 * m_p))
        hi = v * math.sqrt(k_eff * m_r * m_p / (m_r + m_p)) + m_r * cfg.robot.max_accel_mps2
        assert lo < pk < hi, (v, pk, lo, hi)


# ------------------------------------------------------------------------------------------------------
# 5. two walkers head-on pass without sustained contact
# ------------------------------------------------------------------------------------------------------
def _surface_gap(world, q, ta: int, tb: int) -> float:
    sa, ra = F.capsule_segments(world, q, ta)
    sb, rb = F.capsule_segments(world, q, tb)
    return min(F.segment_distance(sa[i, 0], sa[i, 1], sb[j, 0], sb[j, 1]) - ra[i] - rb[j]
               for i in range(3) for j in range(3))


def test_two_walkers_head_on_pass_without_sustained_contact():
    offsets = (0.0, 0.1, 0.3)              # lateral offsets of the two walkers' lines [m]
    lay = F.corridor_layout(2.6, 10.0)
    cfg = F.make_config(len(offsets), crowd=dict(max_pedestrians=2, density_ppm2=1.0, standing_fraction=0.0,
                                                 inattentive_fraction=0.0))
    world = F.make_world(cfg, [lay], F.straight_episodes(1, start_xy=(0.0, 6.0), goal_xy=(1.0, 6.0)))
    world.reset_all()
    end = float(lay.stream_axes[0, 1, 0])
    for w, dy in enumerate(offsets):
        F.place_pedestrian(world, w, 0, (-2.5, dy / 2), yaw=0.0, goal_xy=(end, dy / 2), standing=False,
                           desired_speed=1.34, direction=1)
        F.place_pedestrian(world, w, 1, (2.5, -dy / 2), yaw=math.pi, goal_xy=(-end, -dy / 2), standing=False,
                           desired_speed=1.34, direction=-1)
    tb = world.ped_first_body.numpy()
    gaps = [[] for _ in offsets]

    def record(s):                          # every physics step (100 Hz), at its first substep
        record.n += 1
        if record.n % world.collide_every == 1:
            q = s.body_q.numpy()
            for w in range(len(offsets)):
                gaps[w].append(_surface_gap(world, q, int(tb[w, 0]), int(tb[w, 1])))
    record.n = 0
    with_substep_hook(world, record)
    act = F.actions_for_speed(world, 0.0)
    for _ in range(35):
        world.step(act)
    q, _ = F.body_arrays(world)
    dt_phys = 1.0 / world.cfg.physics.physics_hz
    for w, dy in enumerate(offsets):
        g = np.array(gaps[w])
        overlap_s = float((g < 0.0).sum()) * dt_phys
        assert q[tb[w, 0], 0] > 1.0 and q[tb[w, 1], 0] < -1.0, f"offset {dy}: they did not pass each other"
        assert overlap_s <= 0.1, f"offset {dy}: bodies overlapped for {overlap_s:.2f} s (min gap {g.min():.3f} m)"
        assert g.min() > -0.03, f"offset {dy}: bodies interpenetrated by {-g.min():.3f} m"


# ------------------------------------------------------------------------------------------------------
# 6. force reduction against an independent numpy implementation
# ------------------------------------------------------------------------------------------------------
def numpy_contact_forces(world, q, qd, robot_body: int, torso_body: int, k_bumper: float, damping: float,
                         samples: int = 4001):
    """Force [N] of the robot's cylinder on one pedestrian's three capsules, by brute force: sample each
    capsule axis inside the robot's height slab, take the point nearest to the robot axis (horizontally),
    penetration = R + r - distance, force = k_eff(region) * pen - damping * (relative normal velocity)."""
    g, rc, pc = world.geom, world.cfg.robot, world.cfg.pedestrian
    com = world.model.body_com.numpy()
    seg, rad = F.capsule_segments(world, q, torso_body)
    c = q[robot_body, :2]
    v_r = qd[robot_body, :3]
    total, forces = 0.0, []
    for part in range(3):
        s = np.linspace(0.0, 1.0, samples)[:, None]
        pts = seg[part, 0] + (seg[part, 1] - seg[part, 0]) * s
        pts = pts[(pts[:, 2] >= 0.0) & (pts[:, 2] <= rc.height_m)]
        if len(pts) == 0:
            forces.append(0.0)
            continue
        dxy = pts[:, :2] - c
        dist = np.linalg.norm(dxy, axis=1)
        k = int(np.argmin(dist))
        pen = rc.radius_m + rad[part] - dist[k]
        if pen <= 0.0:
            forces.append(0.0)
            continue
        n = np.r_[dxy[k] / dist[k], 0.0]
        z = pts[k, 2]
        if part > 0:
            region = 0 if z < g.knee_height else 1
        else:
            region = 2 if z < pc.hip_height_m + 0.15 else (3 if z < pc.hip_height_m + 0.35 else 4)
        k_body = kcontact.REGION_STIFFNESS_N_PER_M[region]
        k_eff = 1.0 / (1.0 / k_body + 1.0 / k_bumper)
        b = torso_body + part
        contact = pts[k] - n * rad[part]
        com_w = q[b, :3] + F.quat_rotate_np(q[b, 3:7], com[b])
        v_b = qd[b, :3] + np.cross(qd[b, 3:6], contact - com_w)
        f = max(k_eff * pen - damping * float(np.dot(v_b - v_r, n)), 0.0)
        forces.append(f)
        total += f
    return total, forces


def test_force_reduction_matches_direct_sum_over_raw_contacts():
    """World 0: the robot pressed into two people (one sideways, one face-on, both legs touching) and a
    third one out of reach; world 1: nobody in reach. Bumper damping on, so velocities matter too."""
    lay = F.corridor_layout(4.0, 6.0)
    cfg = F.make_config(2, crowd=dict(max_pedestrians=3, density_ppm2=1.0, standing_fraction=1.0,
                                      inattentive_fraction=1.0),
                        robot=dict(bumper_damping_Ns_per_m=40.0))
    world = F.make_world(cfg, [lay], F.straight_episodes(1, start_xy=(-2.5, -1.5), goal_xy=(2.5, -1.5)))
    world.reset_all()
    F.place_robot(world, 0, (0.0, 0.0), vel_xy=(0.3, 0.1))
    F.place_pedestrian(world, 0, 0, (0.44, 0.0), yaw=LEG_IN_LINE_YAW, inattentive=True)          # near leg 3 cm deep
    F.place_pedestrian(world, 0, 1, (-0.1, 0.33), yaw=-math.pi / 2 + 0.4, inattentive=True)      # legs side by side, both touch
    F.place_pedestrian(world, 0, 2, (1.5, 1.0), yaw=0.0, inattentive=True)                       # out of reach
    F.place_robot(world, 1, (-2.0, 0.0))
    for p, xy in enumerate(((0.0, 0.0), (1.0, 1.0), (2.0, -1.0))):
        F.place_pedestrian(world, 1, p, xy, inattentive=True)
    rb = world.robot_body.numpy()
    tb = world.ped_first_body.numpy()
    rc = cfg.robot
    recorded = []
    orig = world._substep_forces

    def recorder(s):
        q, qd = s.body_q.numpy().copy(), s.body_qd.numpy().copy()   # CPU numpy() is a view
        orig(s)
        recorded.append((q, qd, world.ped_force_now_N.numpy().copy()))

    world._substep_forces = recorder
    world.step(F.actions_for_speed(world, 0.3))
    assert len(recorded) == world.substeps_per_control

    ref = np.zeros((len(recorded), 2, 3))
    for t, (q, qd, now) in enumerate(recorded):
        for w in range(2):
            for p in range(3):
                ref[t, w, p] = numpy_contact_forces(world, q, qd, int(rb[w]), int(tb[w, p]),
                                                    rc.bumper_stiffness_N_per_m, rc.bumper_damping_Ns_per_m)[0]
        np.testing.assert_allclose(now, ref[t], rtol=0.02, atol=0.5, err_msg=f"substep {t}")
    _, parts = numpy_contact_forces(world, *recorded[0][:2], int(rb[0]), int(tb[0, 1]),
                                    rc.bumper_stiffness_N_per_m, rc.bumper_damping_Ns_per_m)
    assert parts[1] > 0 and parts[2] > 0, "both legs of person 1 should touch"
    assert ref[0, 0, 0] > 20.0 and ref[0, 0, 2] == 0.0 and ref[:, 1].max() == 0.0

    per_ped_peak = ref.max(axis=0)
    np.testing.assert_allclose(world.ped_peak_N.numpy(), per_ped_peak, rtol=0.02, atol=0.5)
    np.testing.assert_allclose(world.peak_force_N.numpy(), per_ped_peak.max(axis=1), rtol=0.02, atol=0.5)
    assert list(world.num_peds_in_contact.numpy()) == list((per_ped_peak > 0).sum(axis=1))
    assert list(world.peak_ped.numpy()) == [int(np.argmax(per_ped_peak[0])), -1]
    np.testing.assert_allclose(world.impulse_Ns.numpy(), ref.sum(axis=(0, 2)) * world.dt, rtol=0.02, atol=1e-3)
    np.testing.assert_allclose(world.force_ratio.numpy(), per_ped_peak.max(axis=1) / cfg.contact.pain_threshold_N,
                               rtol=0.02, atol=0.01)
    np.testing.assert_array_equal(world.ped_contact_substeps.numpy(), (ref > 0).sum(axis=0))


# ------------------------------------------------------------------------------------------------------
# 7. impact peak: dt convergence and the closed form
# ------------------------------------------------------------------------------------------------------
def _impact_rig(cases, geom: PedestrianGeometry, rc: RobotConfig, pc: PedestrianBodyConfig):
    """A small Newton model: per case a robot cylinder and a 'person' of three bodies, of which only
    part 1 (a leg capsule) can be reached; the torso body sits 10 m up and leg 2 10 m away. Robot and
    leg slide on planar joints (x, y; the robot also yaws), so the leg's effective mass is its mass and no
    rotation takes part. No gravity, no Newton contacts: the only force is kernels.contact's."""
    b = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    Dof = newton.ModelBuilder.JointDofConfig
    nocol = dict(has_shape_collision=False, has_particle_collision=False, collision_group=0)
    robots, firsts = [], []
    leg_vol = math.pi * geom.leg_radius**2 * 2 * geom.leg_half_height + 4 / 3 * math.pi * geom.leg_radius**3
    x_touch = -(rc.radius_m + geom.leg_radius)
    for k, (v, m_leg) in enumerate(cases):
        y = 10.0 * k
        r = b.add_link(xform=wp.transform((x_touch - 0.01, y, rc.height_m / 2), wp.quat_identity()))
        b.add_shape_cylinder(r, radius=rc.radius_m, half_height=rc.height_m / 2,
                             cfg=newton.ModelBuilder.ShapeConfig(
                                 density=rc.mass_kg / (math.pi * rc.radius_m**2 * rc.height_m), **nocol))
        jr = b.add_joint_d6(-1, r, parent_xform=wp.transform((x_touch - 0.01, y, rc.height_m / 2), wp.quat_identity()),
                            linear_axes=[Dof(axis=newton.Axis.X), Dof(axis=newton.Axis.Y)],
                            angular_axes=[Dof(axis=newton.Axis.Z)])
        b.add_articulation([jr])
        robots.append(r)
        first = None
        for part, pos in enumerate(((0.0, y, 10.0), (0.0, y, pc.hip_height_m), (10.0, y, pc.hip_height_m))):
            body = b.add_link(xform=wp.transform(pos, wp.quat_identity()))
            dens = m_leg / leg_vol if part == 1 else 100.0
            b.add_shape_capsule(body, xform=wp.transform((0.0, 0.0, geom.leg_offset_z), wp.quat_identity()),
                                radius=geom.leg_radius, half_height=geom.leg_half_height,
                                cfg=newton.ModelBuilder.ShapeConfig(density=dens, **nocol))
            j = b.add_joint_d6(-1, body, parent_xform=wp.transform(pos, wp.quat_identity()),
                               linear_axes=[Dof(axis=newton.Axis.X), Dof(axis=newton.Axis.Y)])
            b.add_articulation([j])
            first = body if part == 0 else first
        firsts.append(first)
    model = b.finalize(device=DEV)
    return model, np.array(robots, np.int32), np.array(firsts, np.int32)[:, None]


def _impact_peaks(cases, substeps: int, duration_s: float = 0.6, leg_speeds=None, admittance=None):
    """Run ``_impact_rig``: case k's robot starts at ``cases[k][0]`` m/s and its leg at ``leg_speeds[k]`` (default
    at rest). ``admittance`` None: the robot coasts (no drive); else the robot's PD drive holds its start
    velocity with that contact yield [m/s per N]. Returns the per-case peak [N], impulse [N s], body masses."""
    cfg = F.make_config(1, physics=dict(substeps=substeps))
    rc, pc = cfg.robot, cfg.pedestrian
    geom = PedestrianGeometry.from_config(pc)
    model, robots, firsts = _impact_rig(cases, geom, rc, pc)
    dt = cfg.physics.dt_substep_s
    solver = newton.solvers.SolverXPBD(model, iterations=cfg.physics.xpbd_iterations)
    s0, s1, control = model.state(), model.state(), model.control()
    newton.eval_fk(model, model.joint_q, model.joint_qd, s0)
    qd = s0.body_qd.numpy()
    for k, (v, _) in enumerate(cases):
        qd[robots[k], 0] = v
        if leg_speeds is not None:
            qd[firsts[k, 0] + 1, 0] = leg_speeds[k]
    s0.body_qd.assign(qd)
    M = len(cases)
    arr = lambda a, dt_=wp.int32: wp.array(a, dtype=dt_, device=DEV)  # noqa: E731
    robot_body, first_body = arr(robots), arr(firsts)
    active = arr(np.ones((M, 1), np.int32))
    part_hh = arr([geom.torso_half_height, geom.leg_half_height, geom.leg_half_height], float)
    part_r = arr([geom.torso_radius, geom.leg_radius, geom.leg_radius], float)
    part_oz = arr([geom.leg_offset_z] * 3, float)      # all three bodies carry a leg capsule here
    region_k = arr(kcontact.REGION_STIFFNESS_N_PER_M, float)
    z = lambda shape, dt_=float: wp.zeros(shape, dtype=dt_, device=DEV)  # noqa: E731
    peak, reg, pdir, nsub, now = z((M, 1)), z((M, 1), wp.int32), z((M, 1), wp.vec2), z((M, 1), wp.int32), z((M, 1))
    imp, regpk, sensed = z(M), z((M, kcontact.NUM_REGIONS)), z(M, wp.vec2)
    cmd = wp.array(np.array([[v, 0.0] for v, _ in cases], np.float32), dtype=wp.vec2, device=DEV)
    m_r = float(model.body_mass.numpy()[robots[0]])
    for _ in range(int(round(duration_s / dt))):
        s0.body_f.zero_()
        if admittance is not None:
            wp.launch(kcontrol.robot_pd_drive, dim=M, device=DEV, inputs=[
                s0.body_q, s0.body_qd, robot_body, cmd, z(M), m_r, 1.0, rc.velocity_kp_per_s, rc.max_accel_mps2,
                wp.ones(M, dtype=float, device=DEV), rc.heading_kp_per_s2, rc.heading_kd_per_s, rc.max_yaw_rate_radps,
                rc.max_yaw_accel_radps2, sensed, admittance, rc.max_speed_mps], outputs=[s0.body_f])
        sensed.zero_()
        wp.launch(kcontact.robot_person_contact, dim=(M, 1), device=DEV, inputs=[
            s0.body_q, s0.body_qd, model.body_com, robot_body, first_body, active, part_hh, part_r, part_oz,
            rc.radius_m, rc.height_m, rc.bumper_stiffness_N_per_m, 0.0, geom.knee_height, pc.hip_height_m,
            region_k, dt], outputs=[s0.body_f, peak, reg, pdir, nsub, now, imp, regpk, sensed])
        solver.step(s0, s1, control, None, dt)
        s0, s1 = s1, s0
    assert np.all(reg.numpy() == 0), "the hit should be on the lower leg"
    return peak.numpy()[:, 0], imp.numpy(), model.body_mass.numpy()


def test_impact_peak_converges_in_dt_and_matches_closed_form():
    """Coasting robot (no drive) hits a free leg capsule. Effective mass: the leg slides on a planar joint
    (no rotation), so mu = m_robot m_leg / (m_robot + m_leg) with the leg's own mass: 16.1 % of 75 kg
    (Winter 2009) and, second case, the whole 75 kg body (ISO/TS 15066 Table A.3 uses the whole body
    mass for the lower legs of a standing person). k_eff = 1 / (1 / 60e3 + 1 / k_bumper) (lower leg)."""
    pc, rc = PedestrianBodyConfig(), RobotConfig()
    m_leg = 0.161 * pc.mass_kg
    cases = [(0.3, m_leg), (1.0, m_leg), (0.3, pc.mass_kg), (1.0, pc.mass_kg)]
    p4, imp4, masses = _impact_peaks(cases, substeps=4)
    p8, imp8, _ = _impact_peaks(cases, substeps=8)
    k_eff = 1.0 / (1.0 / kcontact.REGION_STIFFNESS_N_PER_M[0] + 1.0 / rc.bumper_stiffness_N_per_m)
    for k, (v, m) in enumerate(cases):
        m_r, m_l = masses[4 * k], masses[4 * k + 2]
        assert abs(m_r - rc.mass_kg) < 1e-3 * rc.mass_kg and abs(m_l - m) < 1e-3 * m
        mu = m_r * m_l / (m_r + m_l)
        closed = v * math.sqrt(k_eff * mu)
        assert abs(p8[k] - p4[k]) < 0.10 * p8[k], (v, m, p4[k], p8[k])
        assert abs(p8[k] - closed) < 0.20 * closed, (v, m, p8[k], closed)
        # momentum bookkeeping: an elastic collision transfers 2 mu v
        assert abs(imp8[k] - 2 * mu * v) < 0.10 * 2 * mu * v, (imp8[k], 2 * mu * v)


# ------------------------------------------------------------------------------------------------------
# 8. bad input
# ------------------------------------------------------------------------------------------------------
def test_bad_actions_stop_the_robot_and_are_counted_and_bad_config_raises():
    lay = F.corridor_layout(3.0, 6.0)
    cfg = F.make_config(2, crowd=dict(max_pedestrians=2, density_ppm2=1.0))
    world = F.make_world(cfg, [lay], F.straight_episodes(1, start_xy=(-2.4, 0.0), goal_xy=(2.4, 0.0)))
    world.reset_all()
    bad = wp.array(np.array([[np.nan, 0.0, 0.0], [np.inf, -np.inf, 0.5]], np.float32), dtype=float, device=DEV)
    world.step(bad)
    assert world.bad_action_count.numpy()[0] == 3
    # a non-finite speed action is a stop (-1: v_d = 0; 0 would be half the top speed), heading and camera 0
    np.testing.assert_array_equal(world.actions_clean.numpy(), [[-1.0, 0.0, 0.0], [-1.0, 0.0, 0.5]])
    np.testing.assert_array_equal(world.cmd_vel.numpy(), np.zeros((2, 2)))
    world.step(bad)
    assert world.bad_action_count.numpy()[0] == 6
    q, qd = F.body_arrays(world)
    assert np.isfinite(q).all() and np.isfinite(qd).all()
    assert np.isfinite(world.cmd_vel.numpy()).all() and np.isfinite(world.cmd_yaw.numpy()).all()
    assert not world.bad_world.numpy().any()

    with pytest.raises(ConfigError, match="density_ppm2"):
        world.set_density(6.0)
    with pytest.raises(ConfigError, match="density_ppm2"):
        world.set_density(-0.1)
    with pytest.raises(ConfigError, match="density_ppm2"):
        world.set_density(float("nan"))
    with pytest.raises(ConfigError):
        world.set_density(1.0, 0.5)
    with pytest.raises(ConfigError, match="robot.max_speed_mps"):
        RobotConfig(max_speed_mps=-0.5)
    with pytest.raises(ConfigError, match="crowd.density_ppm2"):
        CrowdConfig(density_ppm2=9.0)


@pytest.mark.parametrize("follow", [False, True])
def test_heading_follows_motion_points_the_camera_where_the_robot_drives(follow):
    """a1 = -0.5 asks for motion 90 deg right of the camera. With robot.heading_follows_motion the camera heading
    target is that direction (a2 ignored), held at the current yaw when told to stand still; without it, a2 sets it
    (psi_d = yaw + pi / 4 * a2). Then, in the world, the PD turns the camera to within 10 deg of the motion."""
    yaw0 = 0.3
    lay = F.corridor_layout(6.0, 8.0)
    cfg = F.make_config(3, crowd=dict(max_pedestrians=1, density_ppm2=0.0), robot=dict(heading_follows_motion=follow))
    world = F.make_world(cfg, [lay], F.straight_episodes(1, start_xy=(0.0, 0.0), goal_xy=(3.0, 0.0), start_yaw=yaw0))
    world.reset_all()
    acts = np.array([[1.0, -0.5, 0.7], [-1.0, -0.5, 0.7], [0.0, 0.25, -0.4]], np.float32)
    world.set_actions(wp.array(acts, dtype=float, device=DEV))
    theta = yaw0 + math.pi * acts[:, 1]
    expect = theta if follow else yaw0 + 0.25 * math.pi * acts[:, 2]
    if follow:
        expect[1] = yaw0                                              # a0 = -1: standing still
    np.testing.assert_allclose(world.cmd_yaw.numpy(), expect, atol=1e-5)
    np.testing.assert_allclose(world.cmd_vel.numpy()[0], 1.2 * np.array([math.cos(theta[0]), math.sin(theta[0])]),
                               atol=1e-5)
    if follow:                                                        # hold a world direction: a1 relative to yaw
        def robot_yaw():
            q = F.body_arrays(world)[0][world.robot_body.numpy(), 3:7]
            return np.arctan2(2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2))

        for _ in range(20):
            yaw = robot_yaw()
            a1 = ((-0.6 - yaw + math.pi) % (2 * math.pi) - math.pi) / math.pi   # motion toward -0.6 rad
            world.step(wp.array(np.array([[0.0, a, 0.0] for a in a1], np.float32), dtype=float, device=DEV))
        assert np.all(np.abs(robot_yaw() + 0.6) < math.radians(10.0))
