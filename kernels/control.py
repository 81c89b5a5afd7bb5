"""Robot command and low-level PD control (Bumpybot: omnidirectional base, camera fixed to the body).

Actions (N, 3) in [-1, 1]: a0 -> desired speed v_d = (a0 + 1) / 2 * v_max [m/s]; a1 -> desired motion
heading theta_d = yaw + pi * a1 [rad] (relative to the camera heading, so the policy reasons in its own
frame); a2 -> desired camera heading psi_d = yaw + (pi / 4) * a2 [rad]. The paper's command is then
xdot_d = v_d (cos theta_d, sin theta_d) in the world frame. The PD controller below tracks xdot_d and psi_d
with the drive's force and torque limits (mass * a_max, inertia * alpha_max): a fast robot that is told
to stop still needs v^2 / (2 a_max) to do so, which is where the paper's "mechanical failures" come from.
With ``heading_follows_motion`` (robot.heading_follows_motion, off by default) a2 is ignored and psi_d = theta_d
while the robot is told to move: the camera turns to where the robot drives. A non-finite action is counted
(``bad_action_count``) and makes the robot stop: a0 -> -1 (v_d = 0), a1, a2 -> 0.
"""

import warp as wp

from kernels.geometry import wrap_angle, yaw_of

# heading_follows_motion: below this share of the top speed the commanded direction does not steer the camera
MOVING_FRACTION = wp.constant(0.05)


@wp.kernel
def actions_to_command(
    actions: wp.array2d(dtype=float),              # (N, 3), raw from the learner
    body_q: wp.array(dtype=wp.transform),
    robot_body: wp.array(dtype=wp.int32),
    max_speed: float,
    heading_follows_motion: int,                    # 1: psi_d = theta_d (look where it drives), a2 ignored
    # outputs
    cmd_vel: wp.array(dtype=wp.vec2),               # world-frame desired velocity [m/s]
    cmd_yaw: wp.array(dtype=float),                 # desired yaw [rad]
    actions_clean: wp.array2d(dtype=float),         # sanitised, clamped actions
    bad_action_count: wp.array(dtype=wp.int32),     # (1,) non-finite actions, counted and replaced (below)
):
    w = wp.tid()
    a = wp.vec3(0.0, 0.0, 0.0)
    for i in range(3):
        x = actions[w, i]
        if not wp.isfinite(x):
            # A NaN/inf action means the policy is broken: stop. The speed action a0 -> -1 (v_d = 0; a0 = 0 would
            # be half the top speed), the heading and camera actions -> 0 (straight ahead, camera centred).
            wp.atomic_add(bad_action_count, 0, 1)
            x = 0.0
            if i == 0:
                x = -1.0
        a[i] = wp.clamp(x, -1.0, 1.0)
        actions_clean[w, i] = a[i]
    yaw = yaw_of(wp.transform_get_rotation(body_q[robot_body[w]]))
    v_d = 0.5 * (a[0] + 1.0) * max_speed
    theta = yaw + wp.pi * a[1]
    cmd_vel[w] = wp.vec2(v_d * wp.cos(theta), v_d * wp.sin(theta))
    psi = yaw + 0.25 * wp.pi * a[2]
    if heading_follows_motion != 0:
        psi = yaw                                   # told to stand still: keep looking where it looks
        if v_d > MOVING_FRACTION * max_speed:
            psi = theta
    cmd_yaw[w] = wrap_angle(psi)


@wp.kernel
def robot_pd_drive(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    robot_body: wp.array(dtype=wp.int32),
    cmd_vel: wp.array(dtype=wp.vec2),
    cmd_yaw: wp.array(dtype=float),
    mass: float,
    inertia_z: float,
    velocity_kp: float,
    max_accel: float,
    accel_scale: wp.array(dtype=float),              # per world x max_accel and x max_yaw_accel (the floor's grip,
                                                     # randomization.traction_scale: the wheels turn the base too)
    heading_kp: float,
    heading_kd: float,
    max_yaw_rate: float,
    max_yaw_accel: float,
    contact_force: wp.array(dtype=wp.vec2),          # people's force on the robot, last substep [N, world xy]
    admittance: float,                                # contact yield [m/s per N]; 0: off
    max_speed: float,                                 # cap on the yielding reference [m/s]
    body_f: wp.array(dtype=wp.spatial_vector),
):
    """Wrench of the omni drive: saturated PD on velocity (linear) and on heading (yaw).

    Contact admittance (``robot.contact_admittance_mps_per_N``): the velocity reference gives way to the
    force people exert on the robot, v_ref = v_d + admittance * F, capped at the top speed. Bumpybot's
    torque-sensing wheels measure that force (its location, direction and magnitude); the drive then pushes
    the robot out of an impact with its full acceleration instead of holding the commanded velocity against
    it, and a robot pressing into someone settles where the loop's force m kp (|v_d| - a F) equals F, i.e.
    F = m kp |v_d| / (1 + m kp a) (-> |v_d| / a for a stiff loop; or the drive's limit, if less).
    The force is the previous substep's reading (a sensor lag of one substep)."""
    w = wp.tid()
    rb = robot_body[w]
    qd = body_qd[rb]
    v = wp.spatial_top(qd)
    omega = wp.spatial_bottom(qd)[2]
    v_ref = cmd_vel[w]
    if admittance > 0.0:  # off: the command exactly as given (no renormalisation of its length)
        v_ref = v_ref + contact_force[w] * admittance
        s_ref = wp.length(v_ref)
        if s_ref > max_speed:
            v_ref = v_ref * (max_speed / s_ref)
    acc = (v_ref - wp.vec2(v[0], v[1])) * velocity_kp
    na = wp.length(acc)
    a_max = max_accel * accel_scale[w]
    if na > a_max:
        acc = acc * (a_max / na)
    yaw = yaw_of(wp.transform_get_rotation(body_q[rb]))
    err = wrap_angle(cmd_yaw[w] - yaw)
    omega_d = wp.clamp(heading_kp / wp.max(heading_kd, 1.0e-3) * err, -max_yaw_rate, max_yaw_rate)
    alpha_max = max_yaw_accel * accel_scale[w]
    alpha = wp.clamp(heading_kd * (omega_d - omega), -alpha_max, alpha_max)
    # atomic_add, not body_f[rb] = body_f[rb] + ...: same sum, but an in-place read-modify-write has a
    # wrong adjoint under wp.Tape (the store's adjoint does not clear the gradient the load then adds to)
    wp.atomic_add(body_f, rb, wp.spatial_vector(wp.vec3(acc[0] * mass, acc[1] * mass, 0.0),
                                                wp.vec3(0.0, 0.0, alpha * inertia_z)))
