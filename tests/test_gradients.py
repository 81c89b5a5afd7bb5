"""Gradients (wp.Tape, CPU, float32) of the project's kernels against central finite differences.

Every check is a directional derivative: a loss L = <r, y> of the kernel's outputs y with a random
projection r (fixed seeds), differentiated by the tape (adjoint seeded with r) and by central differences
(L(x + h u) - L(x - h u)) / 2h along random unit directions u of the perturbed inputs; relative error
|tape - fd| / max(|tape|, |fd|) < 1e-2. Inputs are random but valid (people upright, contacts penetrating a
few cm, no pixel on a silhouette edge), away from the kernels' kinks (clamps switching, hit/miss changes).
Each check also requires |fd| to be well above zero, so a missing gradient fails.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import warp as wp

wp.config.log_level = wp.LOG_WARNING

import physics_fixtures as F  # noqa: E402

from kernels import contact as kcontact  # noqa: E402
from kernels import control as kcontrol  # noqa: E402
from kernels import crowd as kcrowd  # noqa: E402
from warpcrowd import differentiable as D  # noqa: E402
from warpcrowd import rewards  # noqa: E402
from warpcrowd.config import CameraConfig, CrowdConfig, PedestrianBodyConfig, RewardConfig, RobotConfig  # noqa: E402

DEV = "cpu"
REL_TOL = 1e-2
# the world's crowd constants (defaults: 75 kg people, 0.3 m robot, tau 0.5 s, A 1000 N, B 0.12 m, ...)
SF_PARAMS = kcrowd.params_from_config(CrowdConfig(), PedestrianBodyConfig().mass_kg, RobotConfig().radius_m)

D.enable_gradients()


# ---------------------------------------------------------------------------------------------- helpers
def directional_check(fn, xs, masks, h=1e-3, seed=0, n_dirs=3, min_abs=1e-3):
    """``fn(xs, grad: bool) -> (loss, [dloss/dx or None])``; compare along ``n_dirs`` random directions.

    ``masks[i]`` selects the entries of ``xs[i]`` that are perturbed (None: input i is held fixed)."""
    rng = np.random.default_rng(seed)
    loss0, grads = fn(xs, True)
    assert np.isfinite(loss0)
    results = []
    for _ in range(n_dirs):
        us = []
        for i, x in enumerate(xs):
            m = masks[i]
            us.append(np.zeros(x.shape) if m is None else rng.standard_normal(x.shape) * m)
        norm = math.sqrt(sum(float((u * u).sum()) for u in us))
        us = [u / norm for u in us]
        ad = sum(float((g.astype(np.float64) * u).sum()) for g, u in zip(grads, us))
        lp = fn([(x + h * u).astype(np.float32) for x, u in zip(xs, us)], False)[0]
        lm = fn([(x - h * u).astype(np.float32) for x, u in zip(xs, us)], False)[0]
        fd = (lp - lm) / (2.0 * h)
        rel = abs(ad - fd) / max(abs(ad), abs(fd), 1e-12)
        results.append((ad, fd, rel))
    msg = "; ".join(f"tape {a:.6g} fd {f:.6g} rel {r:.2e}" for a, f, r in results)
    assert all(abs(f) > min_abs for _, f, _ in results), "finite differences ~ 0, the check is void: " + msg
    assert all(r < REL_TOL for _, _, r in results), msg
    return results


def project(out: wp.array, r: np.ndarray) -> float:
    return float((out.numpy().astype(np.float64).reshape(r.shape) * r).sum())


def seed_grad(out: wp.array, r: np.ndarray) -> wp.array:
    return wp.array(r.astype(np.float32).reshape(out.numpy().shape), dtype=out.dtype, device=DEV)


def upright(xy, z, yaw):
    return np.r_[xy[0], xy[1], z, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)].astype(np.float32)


# ---------------------------------------------------------------------------------------------- crowd
def crowd_scene(seed, N=2, P=5):
    """N worlds of P walkers in a 4 m corridor (walls at y = +-2.1), a robot nearby; torso bodies only."""
    rng = np.random.default_rng(seed)
    nb = N * (1 + P)
    body_q = np.zeros((nb, 7), np.float32)
    body_qd = np.zeros((nb, 6), np.float32)
    ped_first = np.zeros((N, P), np.int32)
    robot = np.zeros(N, np.int32)
    for w in range(N):
        rb = w * (1 + P)
        robot[w] = rb
        body_q[rb] = upright(rng.uniform(-1, 1, 2), 0.25, 0.0)
        pts = []
        while len(pts) < P:        # spaced people (no overlap kink), 0.6 m to 1.6 m from the robot
            p = rng.uniform([-2.5, -1.6], [2.5, 1.6])
            if all(np.linalg.norm(p - q) > 0.55 for q in pts) and 0.6 < np.linalg.norm(p - body_q[rb, :2]) < 3.0:
                pts.append(p)
        for i, p in enumerate(pts):
            b = rb + 1 + i
            ped_first[w, i] = b
            body_q[b] = upright(p, 0.9, rng.uniform(-1, 1))
            body_qd[b, :2] = rng.uniform(-1.2, 1.2, 2)
    goal = rng.uniform([-4, -1.5], [4, 1.5], (N, P, 2)).astype(np.float32)
    v0 = rng.uniform(0.9, 1.6, (N, P)).astype(np.float32)
    box_pose = np.zeros((N, 2, 3), np.float32)
    box_half = np.zeros((N, 2, 3), np.float32)
    box_pose[:, 0] = (0.0, 2.1, 0.0)
    box_pose[:, 1] = (0.0, -2.1, 0.0)
    box_half[:] = (6.0, 0.1, 1.25)
    return dict(body_q=body_q, body_qd=body_qd, ped_first=ped_first, robot=robot, goal=goal, v0=v0,
                box_pose=box_pose, box_half=box_half)


def test_social_force_gradient_matches_finite_differences():
    """Crowd drive: d(wrench)/d(positions, velocities, goals, desired speeds, tau, A, B)."""
    sc = crowd_scene(1)
    N, P = sc["ped_first"].shape
    A = lambda a, dt: wp.array(a, dtype=dt, device=DEV)  # noqa: E731
    first, robot = A(sc["ped_first"], wp.int32), A(sc["robot"], wp.int32)
    active = A(np.ones((N, P), np.int32), wp.int32)
    flags = A(np.zeros((N, P), np.int32), wp.int32)
    box_pose, box_half = A(sc["box_pose"], wp.vec3), A(sc["box_half"], wp.vec3)
    r = np.random.default_rng(2).standard_normal((N, P, 6))
    pos_mask = np.zeros_like(sc["body_q"])
    pos_mask[:, :2] = 1.0          # planar positions (rotations stay unit quaternions)
    vel_mask = np.zeros_like(sc["body_qd"])
    vel_mask[:, :2] = 1.0

    def fn(xs, grad):
        q, qd, goal, v0, params = xs
        arrs = [wp.array(q, dtype=wp.transform, device=DEV, requires_grad=grad),
                wp.array(qd, dtype=wp.spatial_vector, device=DEV, requires_grad=grad),
                wp.array(goal, dtype=wp.vec2, device=DEV, requires_grad=grad),
                wp.array(v0, dtype=float, device=DEV, requires_grad=grad),
                wp.array(params, dtype=float, device=DEV, requires_grad=grad)]
        out = wp.zeros((N, P), dtype=wp.spatial_vector, device=DEV, requires_grad=grad)
        tape = wp.Tape()
        with tape:
            wp.launch(kcrowd.social_force_fit, dim=(N, P), device=DEV, inputs=[
                arrs[0], arrs[1], first, active, flags, arrs[2], arrs[3], robot, box_pose, box_half, arrs[4],
                SF_PARAMS], outputs=[out])
        loss = project(out, r)
        if not grad:
            return loss, None
        tape.backward(grads={out: seed_grad(out, r)})
        return loss, [a.grad.numpy().reshape(x.shape) for a, x in zip(arrs, xs)]

    xs = [sc["body_q"], sc["body_qd"], sc["goal"], sc["v0"], np.array([0.5, 1000.0, 0.25], np.float32)]
    # per-input checks (each must carry gradient) and one over all inputs together
    directional_check(fn, xs, masks=[pos_mask, None, None, None, None], seed=3)
    directional_check(fn, xs, masks=[None, vel_mask, None, None, None], seed=4)
    directional_check(fn, xs, masks=[None, None, np.ones_like(xs[2]), None, None], seed=5)
    directional_check(fn, xs, masks=[None, None, None, np.ones_like(xs[3]), None], seed=6)
    for k, scale in enumerate((1.0, 100.0, 0.02)):      # tau, A, B one at a time, steps in their own units
        m = np.zeros(3, np.float32)
        m[k] = 1.0
        directional_check(fn, xs, masks=[None, None, None, None, m], h=1e-3 * scale, seed=7 + k,
                          min_abs=1e-6)


def test_social_force_fit_equals_social_force():
    """The array-parameter variant is the same force (forward), so calibrating it calibrates the sim."""
    sc = crowd_scene(5)
    N, P = sc["ped_first"].shape
    A = lambda a, dt: wp.array(a, dtype=dt, device=DEV)  # noqa: E731
    common = [A(sc["body_q"], wp.transform), A(sc["body_qd"], wp.spatial_vector), A(sc["ped_first"], wp.int32),
              A(np.ones((N, P), np.int32), wp.int32), A(np.zeros((N, P), np.int32), wp.int32),
              A(sc["goal"], wp.vec2), A(sc["v0"], float), A(sc["robot"], wp.int32), A(sc["box_pose"], wp.vec3),
              A(sc["box_half"], wp.vec3)]
    a = wp.zeros((N, P), dtype=wp.spatial_vector, device=DEV)
    b = wp.zeros((N, P), dtype=wp.spatial_vector, device=DEV)
    wp.launch(kcrowd.social_force, dim=(N, P), device=DEV, inputs=common + [SF_PARAMS], outputs=[a])
    tau_A_B = [SF_PARAMS.relaxation_time_s, SF_PARAMS.repulsion_strength_N, SF_PARAMS.repulsion_range_m]
    wp.launch(kcrowd.social_force_fit, dim=(N, P), device=DEV, inputs=common + [
        A(np.array(tau_A_B, np.float32), float), SF_PARAMS], outputs=[b])
    assert np.array_equal(a.numpy(), b.numpy())
    assert np.abs(a.numpy()).max() > 1.0


# ---------------------------------------------------------------------------------------------- control
def test_robot_command_and_pd_drive_gradient():
    """actions -> (command velocity, yaw) -> PD wrench, and the wrench w.r.t. the robot's velocity and (with
    the contact yield on) the sensed contact force."""
    rng = np.random.default_rng(11)
    N = 4
    q = np.stack([upright(rng.uniform(-1, 1, 2), 0.25, rng.uniform(-1, 1)) for _ in range(N)])
    qd = np.zeros((N, 6), np.float32)
    qd[:, :2] = rng.uniform(-0.4, 0.4, (N, 2))
    qd[:, 5] = rng.uniform(-0.3, 0.3, N)
    actions = rng.uniform(-0.6, 0.6, (N, 3)).astype(np.float32)
    robot = wp.array(np.arange(N, dtype=np.int32), dtype=wp.int32, device=DEV)
    r = rng.standard_normal((N, 6))
    # kp 1 / s keeps the acceleration below its limit (a saturated drive has no gradient in the command's size)
    rc = dict(kp=1.0, amax=3.0, hkp=2.0, hkd=4.0, wmax=4.0, alpha_max=50.0)
    sensed_np = rng.uniform(-20.0, 20.0, (N, 2)).astype(np.float32)   # people's force on the robot [N]
    admittance, top_speed = 0.02, 5.0       # the reference stays below the cap (a clamp would zero the gradient)

    def fn(xs, grad):
        act_np, qd_np, f_np = xs
        act = wp.array(act_np, dtype=float, device=DEV, requires_grad=grad)
        qd_w = wp.array(qd_np, dtype=wp.spatial_vector, device=DEV, requires_grad=grad)
        q_w = wp.array(q, dtype=wp.transform, device=DEV, requires_grad=grad)
        cmd = wp.zeros(N, dtype=wp.vec2, device=DEV, requires_grad=grad)
        yaw = wp.zeros(N, dtype=float, device=DEV, requires_grad=grad)
        clean = wp.zeros((N, 3), dtype=float, device=DEV, requires_grad=grad)
        bad = wp.zeros(1, dtype=wp.int32, device=DEV)
        f = wp.zeros(N, dtype=wp.spatial_vector, device=DEV, requires_grad=grad)
        sensed = wp.array(f_np, dtype=wp.vec2, device=DEV, requires_grad=grad)
        tape = wp.Tape()
        with tape:
            wp.launch(kcontrol.actions_to_command, dim=N, device=DEV, inputs=[act, q_w, robot, 1.2, 0],
                      outputs=[cmd, yaw, clean, bad])
            wp.launch(kcontrol.robot_pd_drive, dim=N, device=DEV, inputs=[
                q_w, qd_w, robot, cmd, yaw, 40.0, 1.8, rc["kp"], rc["amax"], wp.ones(N, dtype=float, device=DEV),
                rc["hkp"], rc["hkd"], rc["wmax"], rc["alpha_max"], sensed, admittance, top_speed], outputs=[f])
        loss = project(f, r)
        if not grad:
            return loss, None
        tape.backward(grads={f: seed_grad(f, r)})
        return loss, [act.grad.numpy(), qd_w.grad.numpy(), sensed.grad.numpy()]

    xs = [actions, qd, sensed_np]
    directional_check(fn, xs, masks=[np.ones_like(actions), None, None], seed=12)
    vm = np.zeros_like(qd)
    vm[:, [0, 1, 5]] = 1.0
    directional_check(fn, xs, masks=[None, vm, None], seed=13)
    directional_check(fn, xs, masks=[None, None, np.ones_like(sensed_np)], seed=14)


# ---------------------------------------------------------------------------------------------- contact
def contact_scene(seed, N=2, P=3):
    """Robot at the origin; P people around it with one leg pressed 1-4 cm into the bumper, torso off it."""
    rng = np.random.default_rng(seed)
    nb = N * (1 + 3 * P)
    q = np.zeros((nb, 7), np.float32)
    qd = np.zeros((nb, 6), np.float32)
    first = np.zeros((N, P), np.int32)
    robot = np.zeros(N, np.int32)
    leg_r, hip_off = 0.07, 0.10
    for w in range(N):
        rb = w * (1 + 3 * P)
        robot[w] = rb
        q[rb] = upright((0.0, 0.0), 0.25, rng.uniform(-0.5, 0.5))
        qd[rb, :2] = rng.uniform(-0.5, 0.5, 2)
        for p in range(P):
            b = rb + 1 + 3 * p
            first[w, p] = b
            ang = 2 * math.pi * p / P + rng.uniform(-0.3, 0.3)
            n = np.array([math.cos(ang), math.sin(ang)])
            t = np.array([-n[1], n[0]])
            # the nearer leg's axis at 0.3 + 0.07 - pen from the robot's axis; hips along the tangent
            pen = rng.uniform(0.01, 0.04)
            leg_xy = n * (0.3 + leg_r - pen)
            yaw = math.atan2(t[1], t[0])
            hip = leg_xy + t * hip_off            # the pressed leg is the torso's right one (side -1)
            q[b] = upright(hip, 0.9, yaw)
            for k, side in enumerate((-1.0, 1.0)):
                q[b + 1 + k] = upright(hip + t * hip_off * side, 0.9, yaw)
            qd[b:b + 3, :2] = rng.uniform(-0.4, 0.4, 2)
    return q, qd, first, robot


def test_robot_person_contact_gradient():
    """Per-substep force on each person and the wrench on every body w.r.t. poses and velocities."""
    q, qd, first_np, robot_np = contact_scene(21)
    N, P = first_np.shape
    first = wp.array(first_np, dtype=wp.int32, device=DEV)
    robot = wp.array(robot_np, dtype=wp.int32, device=DEV)
    active = wp.array(np.ones((N, P), np.int32), dtype=wp.int32, device=DEV)
    com = wp.zeros(q.shape[0], dtype=wp.vec3, device=DEV)
    geom = dict(hh=[0.28, 0.35, 0.35], r=[0.17, 0.07, 0.07], oz=[0.45, -0.42, -0.42])
    hh, rad, oz = (wp.array(geom[k], dtype=float, device=DEV) for k in ("hh", "r", "oz"))
    stiff = wp.array(kcontact.REGION_STIFFNESS_N_PER_M, dtype=float, device=DEV)
    rng = np.random.default_rng(22)
    r_force = rng.standard_normal((N, P))
    r_wrench = rng.standard_normal((q.shape[0], 6)) * 0.01

    def fn(xs, grad):
        q_np, qd_np = xs
        qw = wp.array(q_np, dtype=wp.transform, device=DEV, requires_grad=grad)
        qdw = wp.array(qd_np, dtype=wp.spatial_vector, device=DEV, requires_grad=grad)
        body_f = wp.zeros(q.shape[0], dtype=wp.spatial_vector, device=DEV, requires_grad=grad)
        force_now = wp.zeros((N, P), dtype=float, device=DEV, requires_grad=grad)
        scratch = [wp.zeros((N, P), dtype=float, device=DEV), wp.zeros((N, P), dtype=wp.int32, device=DEV),
                   wp.zeros((N, P), dtype=wp.vec2, device=DEV), wp.zeros((N, P), dtype=wp.int32, device=DEV)]
        tape = wp.Tape()
        with tape:
            wp.launch(kcontact.robot_person_contact, dim=(N, P), device=DEV, inputs=[
                qw, qdw, com, robot, first, active, hh, rad, oz, 0.3, 0.5, 3000.0, 50.0, 0.49, 0.9, stiff, 0.0025],
                outputs=[body_f, *scratch, force_now, wp.zeros(N, dtype=float, device=DEV),
                         wp.zeros((N, kcontact.NUM_REGIONS), dtype=float, device=DEV),
                         wp.zeros(N, dtype=wp.vec2, device=DEV)])
        loss = project(force_now, r_force) + project(body_f, r_wrench)
        if not grad:
            return loss, None
        tape.backward(grads={force_now: seed_grad(force_now, r_force), body_f: seed_grad(body_f, r_wrench)})
        return loss, [qw.grad.numpy(), qdw.grad.numpy()]

    assert fn([q, qd], False)[0] != 0.0
    pm = np.zeros_like(q)
    pm[:, :2] = 1.0
    directional_check(fn, [q, qd], masks=[pm, None], h=2e-4, seed=23)
    vm = np.zeros_like(qd)
    vm[:, :2] = 1.0
    directional_check(fn, [q, qd], masks=[None, vm], h=1e-2, seed=24)


def test_robot_wall_contact_gradient():
    rng = np.random.default_rng(31)
    N = 3
    q = np.stack([upright((rng.uniform(-1, 1), 1.73 + rng.uniform(0.0, 0.03)), 0.25, 0.0) for _ in range(N)])
    qd = np.zeros((N, 6), np.float32)
    qd[:, :2] = rng.uniform(-0.3, 0.3, (N, 2))
    robot = wp.array(np.arange(N, dtype=np.int32), dtype=wp.int32, device=DEV)
    box_pose = wp.array(np.tile([[0.0, 2.1, 0.05]], (N, 1, 1)).astype(np.float32), dtype=wp.vec3, device=DEV)
    box_half = wp.array(np.tile([[6.0, 0.1, 1.25]], (N, 1, 1)).astype(np.float32), dtype=wp.vec3, device=DEV)
    r = rng.standard_normal((N, 6))

    def fn(xs, grad):
        qw = wp.array(xs[0], dtype=wp.transform, device=DEV, requires_grad=grad)
        qdw = wp.array(xs[1], dtype=wp.spatial_vector, device=DEV, requires_grad=grad)
        f = wp.zeros(N, dtype=wp.spatial_vector, device=DEV, requires_grad=grad)
        tape = wp.Tape()
        with tape:
            wp.launch(kcontact.robot_wall_contact, dim=N, device=DEV, inputs=[
                qw, qdw, robot, box_pose, box_half, 0.3, 2.0e5, 2.0e3, 0.0025],
                outputs=[f, wp.zeros(N, dtype=float, device=DEV), wp.zeros(N, dtype=float, device=DEV)])
        loss = project(f, r)
        if not grad:
            return loss, None
        tape.backward(grads={f: seed_grad(f, r)})
        return loss, [qw.grad.numpy(), qdw.grad.numpy()]

    pm = np.zeros_like(q)
    pm[:, :2] = 1.0
    vm = np.zeros_like(qd)
    vm[:, :2] = 1.0
    directional_check(fn, [q, qd], masks=[pm, vm], h=1e-3, seed=32)


def test_contact_reduction_and_soft_peak_gradients():
    """reduce_contacts_per_world: subgradient at the argmax; soft_peak: the smooth peak over (K, N, P)."""
    rng = np.random.default_rng(41)
    N, P, K = 3, 5, 6
    # values at least 5 N apart: a unique argmax that no step of the check moves
    peaks = np.stack([rng.permutation(np.linspace(20.0, 140.0, P)) + rng.uniform(-2, 2, P) for _ in range(N)]).astype(np.float32)

    def fn_hard(xs, grad):
        pk = wp.array(xs[0], dtype=float, device=DEV, requires_grad=grad)
        outs = [wp.zeros(N, dtype=float, device=DEV, requires_grad=grad), wp.zeros(N, dtype=wp.int32, device=DEV),
                wp.zeros(N, dtype=wp.int32, device=DEV), wp.zeros(N, dtype=wp.vec2, device=DEV),
                wp.zeros(N, dtype=wp.int32, device=DEV), wp.zeros(N, dtype=wp.int32, device=DEV),
                wp.zeros(N, dtype=float, device=DEV, requires_grad=grad)]
        tape = wp.Tape()
        with tape:
            wp.launch(kcontact.reduce_contacts_per_world, dim=N, device=DEV, inputs=[
                pk, wp.zeros((N, P), dtype=wp.int32, device=DEV), wp.zeros((N, P), dtype=wp.vec2, device=DEV),
                wp.zeros((N, P), dtype=wp.int32, device=DEV), 130.0], outputs=outs)
        ratio = outs[-1]
        w = np.arange(1, N + 1, dtype=np.float64)
        loss = project(ratio, w)
        if not grad:
            return loss, None
        tape.backward(grads={ratio: seed_grad(ratio, w)})
        return loss, [pk.grad.numpy()]

    res = directional_check(fn_hard, [peaks], [np.ones_like(peaks)], h=0.5, seed=42, min_abs=1e-4)
    _, g = fn_hard([peaks], True)
    expect = np.zeros_like(peaks)
    expect[np.arange(N), peaks.argmax(1)] = np.arange(1, N + 1) / 130.0
    assert np.allclose(g, expect, rtol=1e-5), (g, res)

    forces = rng.uniform(0.0, 120.0, (K, N, P)).astype(np.float32)
    r = rng.standard_normal(N)
    for T in (2.0, 20.0):
        def fn_soft(xs, grad):
            f = wp.array(xs[0], dtype=float, device=DEV, requires_grad=grad)
            tape = wp.Tape()
            _, ratio = D.soft_peak(f, T, 130.0, tape=tape)
            loss = project(ratio, r)
            if not grad:
                return loss, None
            tape.backward(grads={ratio: seed_grad(ratio, r)})
            return loss, [f.grad.numpy()]

        # perturb the entries that carry weight (within 8 T of the world's max; the rest have ~0 gradient)
        near = (forces > forces.max(axis=(0, 2), keepdims=True) - 8.0 * T).astype(np.float32)
        directional_check(fn_soft, [forces], [near], h=0.02 * T, seed=43, min_abs=1e-6)
    # it is a smooth maximum: between the mean and the max, near the max for a small temperature
    _, ratio = D.soft_peak(wp.array(forces, dtype=float, device=DEV), 0.5, 130.0)
    hard = forces.max(axis=(0, 2)) / 130.0
    assert np.all(ratio.numpy() <= hard + 1e-6) and np.all(ratio.numpy() > hard - 0.02)
    _, zero = D.soft_peak(wp.zeros((K, N, P), dtype=float, device=DEV), 2.0, 130.0)
    assert np.all(zero.numpy() == 0.0)


# ---------------------------------------------------------------------------------------------- depth
@pytest.fixture(scope="module")
def depth_world():
    cfg = F.make_config(1, crowd=dict(max_pedestrians=4))
    world = F.make_world(cfg, [F.corridor_layout(3.0, 10.0)])
    world.reset_all()
    F.place_robot(world, 0, (-1.5, 0.2), yaw=0.1)
    for p, xy in enumerate([(0.2, 0.3), (1.0, -0.7), (2.2, 0.8), (0.6, 1.1)]):
        F.place_pedestrian(world, 0, p, xy, yaw=0.3 * p)
    return world


def test_differentiable_ray_cast_matches_renderer(depth_world):
    """cast_rays_kernel (brute force) gives the depth the BVH renderer (SensorCamera) gives."""
    from warpcrowd.sensors import DepthSensor

    cam = CameraConfig(noise_std_m_per_m2=0.0, dropout_prob=0.0)
    world = depth_world
    ref = DepthSensor(world.model, cam, world.robot_body, seed=0).render(world.state_0).numpy()
    z, _, _ = D.depth_image(world, cam, world.state_0.body_q)
    got = z.numpy()
    close = np.abs(got - ref) < 0.01
    assert (ref > 0).mean() > 0.9 and close.mean() > 0.98, (close.mean(), np.abs(got - ref).max())


def test_depth_gradient_wrt_robot_and_people_poses(depth_world):
    world = depth_world
    cam = CameraConfig(width_px=16, height_px=12, noise_std_m_per_m2=0.0, dropout_prob=0.0)
    q0 = world.state_0.body_q.numpy().copy()
    rb = int(world.robot_body.numpy()[0])
    torsos = world.ped_first_body.numpy()[0]
    h = 1e-3

    def depth_of(q_np, grad=False):
        q = wp.array(q_np, dtype=wp.transform, device=DEV, requires_grad=grad)
        tape = wp.Tape()
        z, _, _ = D.depth_image(world, cam, q, tape=tape)
        return q, z, tape

    rng = np.random.default_rng(51)
    r = rng.standard_normal((1, cam.height_px, cam.width_px))
    mask = np.zeros_like(q0)
    mask[rb, :2] = 1.0                      # the robot's planar position (the camera rides on it)
    for b in torsos:                        # each person moves rigidly: torso and both legs together
        mask[b:b + 3, :2] = 1.0
    u = rng.standard_normal(q0.shape) * mask
    for b in torsos:
        u[b + 1:b + 3, :2] = u[b, :2]
    u /= np.linalg.norm(u)
    # pixels whose hit changes within +-h (silhouette edges, range gate) are kinks: leave them out
    zp = depth_of((q0 + h * u).astype(np.float32))[1].numpy()
    zm = depth_of((q0 - h * u).astype(np.float32))[1].numpy()
    z0 = depth_of(q0)[1].numpy()
    smooth = (np.abs(zp - zm) < 0.05) & (zp > 0) & (zm > 0) & (z0 > 0)
    assert smooth.mean() > 0.8
    rs = r * smooth
    q, z, tape = depth_of(q0, grad=True)
    tape.backward(grads={z: seed_grad(z, rs)})
    ad = float((q.grad.numpy().astype(np.float64) * u).sum())
    fd = float(((zp - zm).astype(np.float64) * rs).sum()) / (2 * h)
    assert abs(fd) > 1e-2 and abs(ad - fd) / max(abs(ad), abs(fd)) < REL_TOL, (ad, fd)


# ---------------------------------------------------------------------------------------------- rewards
def test_reward_terms_gradient():
    """The differentiable reward terms (torch autograd, float32) against central differences."""
    g = torch.Generator().manual_seed(61)
    N = 6
    cfg = RewardConfig()
    x = dict(progress=torch.rand(N, generator=g) * 0.2 - 0.05, dist=torch.rand(N, generator=g) * 1.5 + 0.6,
             ratio=torch.rand(N, generator=g) * 0.8, act=torch.rand(N, 3, generator=g) * 2 - 1,
             prev=torch.rand(N, 3, generator=g) * 2 - 1, behind=torch.rand(N, generator=g) * 0.5)
    viol, reached = torch.zeros(N, dtype=torch.bool), torch.zeros(N, dtype=torch.bool)

    def total(v):
        ctx = rewards.StepContext(v["progress"], v["dist"], v["ratio"], viol, reached, v["act"], v["prev"],
                                  v["behind"])
        return rewards.compute(cfg, ctx)[0].sum()

    leaves = {k: t.clone().requires_grad_(True) for k, t in x.items()}
    total(leaves).backward()
    gen = np.random.default_rng(62)
    u = {k: torch.tensor(gen.standard_normal(t.shape), dtype=torch.float32) for k, t in x.items()}
    norm = math.sqrt(sum(float((v * v).sum()) for v in u.values()))
    u = {k: v / norm for k, v in u.items()}
    ad = sum(float((leaves[k].grad * u[k]).sum()) for k in x)
    h = 1e-3
    with torch.no_grad():
        fd = (float(total({k: x[k] + h * u[k] for k in x})) - float(total({k: x[k] - h * u[k] for k in x}))) / (2 * h)
    assert abs(fd) > 1e-3 and abs(ad - fd) / max(abs(ad), abs(fd)) < REL_TOL, (ad, fd)


# ---------------------------------------------------------------------------------------------- XPBD horizon
def test_peak_force_gradient_through_xpbd_matches_finite_differences():
    """A robot driving into a standing person: d(peak force ratio over one control step)/d(command)."""
    cfg = F.make_config(1, crowd=dict(max_pedestrians=2))
    world = F.make_world(cfg, [F.corridor_layout(4.0, 12.0)])
    world.reset_all()
    F.place_robot(world, 0, (0.0, 0.0), vel_xy=(0.8, 0.0))
    F.place_pedestrian(world, 0, 0, (0.42, 0.05))
    F.park_pedestrian(world, 0, 1)
    hz = D.ContactHorizon(world, horizon_substeps=40, temperature_N=2.0)
    cmd = np.array([[1.0, 0.2]], np.float32)
    res = hz.run(cmd)
    assert res.peak_force_N[0] > 20.0                       # it really presses the person
    assert res.force_ratio[0] <= res.peak_force_N[0] / 130.0 + 1e-6
    g = res.d_ratio_d_cmd_vel[0]
    h = 1e-2
    for i in range(2):
        e = np.zeros((1, 2), np.float32)
        e[0, i] = h
        fd = (hz.run(cmd + e, requires_grad=False).force_ratio[0]
              - hz.run(cmd - e, requires_grad=False).force_ratio[0]) / (2 * h)
        assert abs(fd) > 1e-3 and abs(g[i] - fd) / max(abs(g[i]), abs(fd)) < REL_TOL, (i, g, fd)
    # driving harder into the person raises the peak; the world itself was not advanced
    assert g[0] > 0.0
    wrapper = D.peak_force_gradient(world, cmd, horizon_substeps=40)
    assert np.allclose(wrapper.d_ratio_d_cmd_vel, g, rtol=1e-5)
