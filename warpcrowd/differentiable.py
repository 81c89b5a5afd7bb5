"""Differentiable simulation with ``wp.Tape``: gradients through the crowd drive, the robot's PD drive, the
compliant contact and its reduction, the depth ray cast, and Newton's XPBD step.

What is differentiable (reverse mode, ``wp.Tape``, CPU and CUDA; checked against central finite differences
in ``tests/test_gradients.py``):

* ``kernels.crowd.social_force`` / ``social_force_fit`` (the crowd drive; ``social_force_fit`` reads tau, A
  and B from an array so that they get gradients), ``apply_ped_drive``, ``update_goals`` (goal from position);
* ``kernels.control.actions_to_command`` and ``robot_pd_drive`` (w.r.t. actions, commanded velocity, state);
* ``kernels.contact.robot_person_contact`` (per-substep force on each person, the wrench it applies) and
  ``robot_wall_contact`` (the wrench), ``reduce_contacts_per_world`` (peak force: a subgradient at the argmax),
  ``soft_peak_accumulate`` / ``soft_peak_finish`` (a softmax-weighted smooth peak over substeps and people, temperature T);
* ``kernels.depth.camera_transforms_kernel``, ``world_rays_kernel``, ``cast_rays_kernel`` (distance along each
  ray to people, boxes and the floor), ``ray_distance_to_gated_z_kernel``;
* Newton's ``SolverXPBD.step`` on states made with ``requires_grad=True`` (it then allocates fresh buffers
  per iteration instead of updating in place); contacts found by the collision pipeline are inputs (their
  selection is not differentiated);
* the reward terms (torch): progress, path deviation, disturbance (= force ratio), action rate.

Not differentiable (piecewise constant, discrete or random; their gradient is zero or undefined):
resets and episode draws (``kernels.resets``), the collision pipeline's contact selection, the running
per-substep peak kept in place by ``robot_person_contact`` (``ped_peak_N``; use the per-substep forces and
the soft peak instead), integer outputs (regions, counters, argmax indices), the depth sensor's noise,
dropout and frame history, Newton's BVH renderer (``SensorCamera`` / ``intersect_ray``: use
``cast_rays_kernel`` for gradients), hit/miss and which shape is nearest, the range gate, and the violation,
goal and time reward terms. Clamps and saturations (drive force limits, max(., 0) of a contact) give zero
gradient where they are active and a kink at the switch.

Two uses built on it: :func:`peak_force_gradient` (below) and ``python -m warpcrowd.calibrate``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

import numpy as np
import warp as wp

from kernels import contact as kcontact
from kernels import control as kcontrol
from kernels import crowd as kcrowd
from kernels import depth as kdepth

# Warp modules whose kernels are recorded on the tape of a horizon rollout: the project's, and Newton's
# XPBD kernels. Their backward code is generated only when the module's ``enable_backward`` option is on
# (tests switch it off globally to save compile time), see ``enable_gradients``.
PROJECT_MODULES = (kcrowd, kcontrol, kcontact, kdepth)
NEWTON_SOLVER_MODULES = ("newton._src.solvers.xpbd.kernels", "newton._src.solvers.solver",
                         "newton._src.sim.articulation")


def enable_gradients(extra_modules=()) -> None:
    """Turn on backward code generation for the project's kernels, Newton's XPBD kernels and ``extra_modules``.

    Warp reads ``wp.config.enable_backward`` once, when a module is first created; the tests and benchmarks
    switch it off. Setting the module option marks the module for a rebuild (forward code is the same; the
    compiled module with adjoints is cached separately in the kernel cache).
    """
    mods = list(PROJECT_MODULES) + [importlib.import_module(m) for m in NEWTON_SOLVER_MODULES] + list(extra_modules)
    for m in mods:
        if not wp.get_module_options(m).get("enable_backward", True):
            wp.set_module_options({"enable_backward": True}, m)


def _check_tape_modules(tape: wp.Tape) -> None:
    """Every kernel on ``tape`` must have its backward pass, else its gradient would silently be missing."""
    missing = set()
    for launch in tape.launches:
        kernel = launch[0] if isinstance(launch, (list, tuple)) else None
        if isinstance(kernel, wp.Kernel):
            opts = dict(kernel.module.options)
            opts.update(kernel.options)
            if not opts.get("enable_backward", True):
                missing.add(f"{kernel.module.name}.{kernel.key}")
    if missing:
        raise RuntimeError(f"kernels recorded without a backward pass: {sorted(missing)}; pass their modules "
                           f"to warpcrowd.differentiable.enable_gradients(extra_modules=...) first")


@wp.kernel
def _row_max(values: wp.array3d(dtype=float), out_max: wp.array(dtype=float)):
    k, w, p = wp.tid()
    wp.atomic_max(out_max, w, values[k, w, p])


def soft_peak(forces_N: wp.array, temperature_N: float, pain_threshold_N: float, tape: wp.Tape | None = None):
    """Smooth maximum over substeps and people of ``forces_N`` (K, N, P) per world: (soft peak [N], ratio).

    The softmax-weighted mean ``sum f w / sum w``, ``w = exp((f - m) / T)`` (see ``kernels.contact``), m the
    hard max, computed off the tape (a constant shift). The sums are recorded on ``tape`` if given.
    """
    if not temperature_N > 0.0:
        raise ValueError(f"temperature_N={temperature_N!r} must be > 0")
    K, N, P = forces_N.shape
    dev = forces_N.device
    shift = wp.zeros(N, dtype=float, device=dev)
    wp.launch(_row_max, dim=(K, N, P), inputs=[forces_N], outputs=[shift], device=dev, record_tape=False)
    rg = forces_N.requires_grad
    sums = [wp.zeros(N, dtype=float, device=dev, requires_grad=rg) for _ in range(2)]
    peak = wp.zeros(N, dtype=float, device=dev, requires_grad=rg)
    ratio = wp.zeros(N, dtype=float, device=dev, requires_grad=rg)

    def run():
        wp.launch(kcontact.soft_peak_accumulate, dim=(K, N, P), inputs=[forces_N, shift, float(temperature_N)],
                  outputs=sums, device=dev)
        wp.launch(kcontact.soft_peak_finish, dim=N, inputs=[*sums, float(pain_threshold_N)],
                  outputs=[peak, ratio], device=dev)

    if tape is not None:
        with tape:
            run()
    else:
        run()
    return peak, ratio


# --------------------------------------------------------------------------------------------------
# Gradient of the peak contact force with respect to the commanded velocity
# --------------------------------------------------------------------------------------------------


@dataclass
class PeakForceGradient:
    """Result of :func:`peak_force_gradient` for N worlds."""

    force_ratio: np.ndarray          # (N,) smooth peak contact force over the horizon / pain threshold
    peak_force_N: np.ndarray         # (N,) the hard peak over the horizon [N] (for reference)
    d_ratio_d_cmd_vel: np.ndarray    # (N, 2) gradient of force_ratio w.r.t. the world-frame command [1/(m/s)]


class ContactHorizon:
    """A short, differentiable rollout of a ``CrowdWorld`` from its current state under a fixed command.

    It runs what ``CrowdWorld._simulate_eager`` runs (goal update and social force every physics step, robot
    PD drive, compliant robot-person and robot-wall contact, XPBD on the world's model), recorded on a
    ``wp.Tape``: every substep writes its own state (``model.state(requires_grad=True)``), every physics step
    its own contacts, goals and crowd wrench, so nothing the backward pass reads is overwritten. The world
    itself is not advanced. The collision pipeline runs off the tape (contacts are inputs).

    Memory grows with the horizon (one state per substep); keep it to a few control steps.
    """

    def __init__(self, world, horizon_substeps: int | None = None, temperature_N: float = 2.0):
        import newton

        enable_gradients()
        self.world = world
        self.model = world.model
        self.K = int(horizon_substeps if horizon_substeps is not None else world.substeps_per_control)
        if self.K < 1:
            raise ValueError(f"horizon_substeps={self.K} must be >= 1")
        if not temperature_N > 0.0:
            raise ValueError(f"temperature_N={temperature_N!r} must be > 0")
        self.temperature_N = float(temperature_N)
        self.solver = newton.solvers.SolverXPBD(self.model, iterations=world.cfg.physics.xpbd_iterations)
        N, P, dev = world.num_worlds, world.max_peds, world.device
        self.n_physics = (self.K + world.collide_every - 1) // world.collide_every
        self.contacts = [world.pipe.contacts() for _ in range(self.n_physics)]
        z = lambda shape, dt: wp.zeros(shape, dtype=dt, device=dev)  # noqa: E731
        self.scratch = dict(peak=z((N, P), float), region=z((N, P), wp.int32), dir=z((N, P), wp.vec2),
                            substeps=z((N, P), wp.int32), impulse=z(N, float),
                            region_peak=z((N, kcontact.NUM_REGIONS), float), wall_peak=z(N, float),
                            wall_impulse=z(N, float))

    def _physics_step_inputs(self, s, j, goal, lateral, direction, drive):
        w, c = self.world, self.world.cfg.crowd
        wp.launch(kcrowd.update_goals, dim=(w.num_worlds, w.max_peds), device=w.device, inputs=[
            s.body_q, w.ped_first_body, w.ped_active, w.ped_flags, w.ped_stream, lateral, direction,
            c.goal_reached_radius_m, w.world_lane_side], outputs=[goal])
        wp.launch(kcrowd.social_force, dim=(w.num_worlds, w.max_peds), device=w.device, inputs=[
            s.body_q, s.body_qd, w.ped_first_body, w.ped_active, w.ped_flags, goal, w.ped_desired_speed,
            w.robot_body, w.box_pose, w.box_half, w.social_force_params], outputs=[drive])

    def _substep(self, s0, s1, contacts, drive, cmd_vel, cmd_yaw, force_slice, sensed_in, sensed_out):
        from warpcrowd.world import WALL_DAMPING_NS_PER_M, WALL_STIFFNESS_N_PER_M

        w, rc, sc = self.world, self.world.cfg.robot, self.scratch
        N, P, dev = w.num_worlds, w.max_peds, w.device
        wp.launch(kcrowd.apply_ped_drive, dim=(N, P), device=dev, inputs=[w.ped_first_body, drive],
                  outputs=[s0.body_f])
        wp.launch(kcontrol.robot_pd_drive, dim=N, device=dev, inputs=[
            s0.body_q, s0.body_qd, w.robot_body, cmd_vel, cmd_yaw, w.robot_mass, w.robot_inertia_z,
            rc.velocity_kp_per_s, rc.max_accel_mps2, w.robot_traction_scale, rc.heading_kp_per_s2,
            rc.heading_kd_per_s, rc.max_yaw_rate_radps, rc.max_yaw_accel_radps2, sensed_in,
            rc.contact_admittance_mps_per_N, rc.max_speed_mps], outputs=[s0.body_f])
        wp.launch(kcontact.robot_person_contact, dim=(N, P), device=dev, inputs=[
            s0.body_q, s0.body_qd, self.model.body_com, w.robot_body, w.ped_first_body, w.ped_active,
            w.part_half_height, w.part_radius, w.part_offset_z, rc.radius_m, rc.height_m,
            rc.bumper_stiffness_N_per_m, rc.bumper_damping_Ns_per_m, w.geom.knee_height,
            w.cfg.pedestrian.hip_height_m, w.region_stiffness, w.dt,
        ], outputs=[s0.body_f, sc["peak"], sc["region"], sc["dir"], sc["substeps"], force_slice, sc["impulse"],
                    sc["region_peak"], sensed_out])
        wp.launch(kcontact.robot_wall_contact, dim=N, device=dev, inputs=[
            s0.body_q, s0.body_qd, w.robot_body, w.box_pose, w.box_half, rc.radius_m, WALL_STIFFNESS_N_PER_M,
            WALL_DAMPING_NS_PER_M, w.dt], outputs=[s0.body_f, sc["wall_peak"], sc["wall_impulse"]])
        self.solver.step(s0, s1, w.control, contacts, w.dt)

    def run(self, cmd_vel, cmd_yaw=None, requires_grad: bool = True) -> PeakForceGradient:
        """Roll out the horizon under ``cmd_vel`` (N, 2) [m/s, world frame] and ``cmd_yaw`` (N,) [rad]
        (default: the world's current command yaw); with ``requires_grad`` also the gradient."""
        w, dev, K = self.world, self.world.device, self.K
        N, P = w.num_worlds, w.max_peds
        cmd_np = np.asarray(cmd_vel, np.float32).reshape(N, 2)
        if not np.all(np.isfinite(cmd_np)):
            raise ValueError("cmd_vel must be finite")
        cmd = wp.array(cmd_np, dtype=wp.vec2, device=dev, requires_grad=requires_grad)
        yaw = wp.clone(w.cmd_yaw) if cmd_yaw is None else wp.array(
            np.asarray(cmd_yaw, np.float32).reshape(N), dtype=float, device=dev)
        for a in self.scratch.values():
            a.zero_()
        states = [self.model.state(requires_grad=requires_grad) for _ in range(K + 1)]
        for name in ("body_q", "body_qd"):
            wp.copy(getattr(states[0], name), getattr(w.state_0, name))
        forces = wp.zeros((K, N, P), dtype=float, device=dev, requires_grad=requires_grad)
        # the drive's sensed contact force: substep k reads sensed[k] (the one before it), writes sensed[k + 1]
        sensed = [wp.zeros(N, dtype=wp.vec2, device=dev, requires_grad=requires_grad) for _ in range(K + 1)]
        wp.copy(sensed[0], w.robot_contact_force_N)
        direction = wp.clone(w.ped_direction)
        tape = wp.Tape()
        drive = None
        for k in range(K):
            s0, s1 = states[k], states[k + 1]
            if k % w.collide_every == 0:
                j = k // w.collide_every
                w.pipe.collide(s0, self.contacts[j])          # off the tape: contacts are inputs
                goal = wp.clone(w.ped_goal, requires_grad=requires_grad)
                lateral = wp.clone(w.ped_lateral)
                direction = wp.clone(direction)               # update_goals may turn walkers in place
                drive = wp.zeros((N, P), dtype=wp.spatial_vector, device=dev, requires_grad=requires_grad)
                with tape:
                    self._physics_step_inputs(s0, j, goal, lateral, direction, drive)
            with tape:
                self._substep(s0, s1, self.contacts[k // w.collide_every], drive, cmd, yaw, forces[k],
                              sensed[k], sensed[k + 1])
        peak_soft, ratio = soft_peak(forces, self.temperature_N, w.cfg.contact.pain_threshold_N, tape=tape)
        hard = forces.numpy().reshape(K, N, P).max(axis=(0, 2)) if P else np.zeros(N, np.float32)
        grad = np.zeros((N, 2), np.float32)
        if requires_grad:
            _check_tape_modules(tape)
            tape.backward(grads={ratio: wp.ones(N, dtype=float, device=dev)})
            grad = cmd.grad.numpy().reshape(N, 2).copy()    # worlds are independent: d sum / d cmd_w = d ratio_w / d cmd_w
            tape.zero()
        return PeakForceGradient(force_ratio=ratio.numpy().copy(), peak_force_N=hard.astype(np.float32),
                                 d_ratio_d_cmd_vel=grad)


def peak_force_gradient(world, cmd_vel, horizon_substeps: int | None = None, temperature_N: float = 2.0,
                        cmd_yaw=None) -> PeakForceGradient:
    """d(peak contact force ratio)/d(commanded velocity) over a short horizon from the world's current state.

    ``world`` is a ``CrowdWorld`` (after a reset); ``cmd_vel`` (N, 2) the world-frame velocity command [m/s]
    held over ``horizon_substeps`` substeps (default one control step, 40 at 400 Hz). The peak is the smooth
    maximum of ``soft_peak`` over substeps and people at ``temperature_N``, divided by the pain threshold
    (130 N). A positive component means: commanding more velocity along that axis raises the peak.
    Use it to check a policy's safety behaviour (does its command move against the gradient near people?)
    or to shape it (a penalty on the ratio with this gradient). See docs/differentiable.md.
    """
    return ContactHorizon(world, horizon_substeps, temperature_N).run(cmd_vel, cmd_yaw)


# --------------------------------------------------------------------------------------------------
# Differentiable depth image
# --------------------------------------------------------------------------------------------------


def depth_image(world, camera_cfg, body_q: wp.array, tape: wp.Tape | None = None, floor: bool = True):
    """Gated z-depth (N * C, H, W) [m] of the robot's cameras (``CameraConfig``, no noise) from ``body_q``,
    by the differentiable ``cast_rays_kernel`` (people, boxes, the floor) instead of the BVH renderer.

    Recorded on ``tape`` if given: d(depth)/d(body_q) covers the robot's pose (the camera moves with it) and
    the people's poses. Returns (depth, ray distances, rays dict) so callers can seed gradients on either.
    """
    from warpcrowd.sensors import CameraRig

    enable_gradients()
    rig = CameraRig(camera_cfg)
    N, C, dev = world.num_worlds, rig.num_cams, world.device
    H, W = camera_cfg.height_px, camera_cfg.width_px
    rg = body_q.requires_grad
    mount_pos, mount_rot = rig.mount_arrays(dev)
    rays_cam = rig.camera_rays(dev)
    cam_tf = wp.zeros(N * C, dtype=wp.transformf, device=dev, requires_grad=rg)
    n = N * C * H * W
    origin = wp.zeros(n, dtype=wp.vec3, device=dev, requires_grad=rg)
    direction = wp.zeros(n, dtype=wp.vec3, device=dev, requires_grad=rg)
    ray_world = wp.zeros(n, dtype=wp.int32, device=dev)
    dist = wp.zeros(n, dtype=float, device=dev, requires_grad=rg)
    z = wp.zeros((N * C, H, W), dtype=float, device=dev, requires_grad=rg)

    def run():
        wp.launch(kdepth.camera_transforms_kernel, dim=(N, C), inputs=[body_q, world.robot_body, mount_pos, mount_rot],
                  outputs=[cam_tf], device=dev)
        wp.launch(kdepth.world_rays_kernel, dim=(N * C, H, W), inputs=[cam_tf, rays_cam, C],
                  outputs=[origin, direction, ray_world], device=dev)
        wp.launch(kdepth.cast_rays_kernel, dim=n, inputs=[
            origin, direction, ray_world, body_q, world.ped_first_body, world.ped_active, world.part_half_height,
            world.part_radius, world.part_offset_z, world.box_pose, world.box_half, int(floor)],
            outputs=[dist], device=dev)
        wp.launch(kdepth.ray_distance_to_gated_z_kernel, dim=(N * C, H, W), inputs=[
            dist, rays_cam, float(camera_cfg.min_range_m), float(camera_cfg.max_range_m)], outputs=[z], device=dev)

    if tape is not None:
        with tape:
            run()
    else:
        run()
    return z, dist, dict(origin=origin, direction=direction, world=ray_world, camera_tf=cam_tf)
