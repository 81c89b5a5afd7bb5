"""Fit the crowd's parameters to Weidmann's (1993) fundamental diagram by gradient descent through the
crowd-drive kernel (wp.Tape).

    python -m warpcrowd.calibrate --out benchmarks/results/calibration_cpu.json --plot docs/img/calibration_cpu.png
    python train/run.py --config benchmarks/results/calibration_cpu.json ...     # train with the fitted crowd

Fitted: desired-speed mean v0 [m/s], relaxation time tau [s], interaction strength A [N] and range B [m]
(``CrowdConfig.desired_speed_mean_mps``, ``relaxation_time_s``, ``repulsion_strength_N``,
``repulsion_range_m``); every other crowd value stays at its configured default.

The differentiable model (documented reduction of the full simulation): pedestrians are point masses
(``pedestrian.mass_kg``) driven by the same social-force function as the simulation (``kernels.crowd``:
``social_force_fit`` = ``social_force`` with tau, A, B read from an array; goals from ``update_goals``),
integrated with a semi-implicit Euler step at the physics rate (100 Hz) in a *periodic* corridor (length
``length_m``, walls at +-width/2; people see their images one corridor length ahead and behind), two
opposing streams in right-hand lanes as in ``benchmarks/fundamental_diagram.py``. There are no capsule
bodies, legs or Newton contacts: overlaps are resisted by the social force's body term k (x)+ only. One world
per density, so the density is exact (N / area). The speeds are averaged over the measurement window after
a warm-up; the gradient is truncated backpropagation over 0.1 s chunks of that window (each chunk from its
start state; see ``PeriodicCorridor.simulate`` for why).

Loss: mean over densities of ((v_sim - v_W) / v_W)^2, v_W = Weidmann's speed at that density. Adam on the
logarithms of the four parameters (steps are relative), each kept in a plausible range (``BOUNDS``).

Success looks like: a progress bar with the loss falling, a JSON config (``{"crowd": {...}, "meta": {...}}``,
loadable with ``train/run.py --config``) and, with ``--plot``, simulated vs Weidmann speeds before and after.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from kernels import crowd as kcrowd
from warpcrowd.config import ConfigError, CrowdConfig, PedestrianBodyConfig, PhysicsConfig, RobotConfig

PARAM_NAMES = ("desired_speed_mean_mps", "relaxation_time_s", "repulsion_strength_N", "repulsion_range_m")
BOUNDS = {"desired_speed_mean_mps": (0.8, 2.0), "relaxation_time_s": (0.2, 2.0),
          "repulsion_strength_N": (100.0, 5000.0), "repulsion_range_m": (0.03, 0.5)}
DEFAULT_DENSITIES = (0.5, 0.75, 1.0, 1.25, 1.5, 1.75)


def weidmann_speed_mps(density_ppm2):
    """Weidmann's fundamental diagram v(rho) = 1.34 (1 - exp(-1.913 (1/rho - 1/5.4))) [m/s].

    Weidmann, U. (1993), "Transporttechnik der Fussgaenger", Schriftenreihe des IVT Nr. 90, ETH Zurich:
    free speed 1.34 m/s, jam density 5.4 p/m^2, gamma = 1.913 p/m^2.
    """
    rho = np.asarray(density_ppm2, np.float64)
    return 1.34 * (1.0 - np.exp(-1.913 * (1.0 / rho - 1.0 / 5.4)))


# ---------------------------------------------------------------------------------------------- kernels
@wp.kernel
def desired_speeds(params: wp.array(dtype=float), z: wp.array2d(dtype=float), std: float, lo: float, hi: float,
                   v0: wp.array2d(dtype=float)):
    """v0 = clamp(mean + std z, lo, hi) per person; params[0] is the mean (a gradient flows to it)."""
    w, i = wp.tid()
    v0[w, i] = wp.clamp(params[0] + std * z[w, i], lo, hi)


@wp.kernel
def fit_param_slice(params: wp.array(dtype=float), out: wp.array(dtype=float)):
    """(tau, A, B) from the four fitted parameters, for ``social_force_fit``."""
    k = wp.tid()
    out[k] = params[k + 1]


@wp.kernel
def integrate_periodic(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    ped_first_body: wp.array2d(dtype=wp.int32),   # (N, 3P): P people, then their images at +L and -L
    ped_drive: wp.array2d(dtype=wp.spatial_vector),
    num_people: int,
    mass: float,
    dt: float,
    length: float,
    body_q_out: wp.array(dtype=wp.transform),
    body_qd_out: wp.array(dtype=wp.spatial_vector),
):
    """Semi-implicit Euler for point pedestrians in a periodic corridor (x wraps to [-L/2, L/2)), and their
    images; orientation is not integrated (the crowd drive's torque acts on a body this model has not)."""
    w, i = wp.tid()
    b = ped_first_body[w, i]
    X = body_q[b]
    f = wp.spatial_top(ped_drive[w, i])
    v = wp.spatial_top(body_qd[b]) + wp.vec3(f[0], f[1], 0.0) * (dt / mass)
    p = wp.transform_get_translation(X) + v * dt
    x = p[0] - length * wp.floor((p[0] + 0.5 * length) / length)   # the wrap: gradient 1 (piecewise constant shift)
    rot = wp.transform_get_rotation(X)
    qd = wp.spatial_vector(v, wp.vec3(0.0, 0.0, 0.0))
    body_q_out[b] = wp.transform(wp.vec3(x, p[1], p[2]), rot)
    body_qd_out[b] = qd
    for k in range(2):
        img = ped_first_body[w, num_people * (k + 1) + i]
        shift = length
        if k == 1:
            shift = -length
        body_q_out[img] = wp.transform(wp.vec3(x + shift, p[1], p[2]), rot)
        body_qd_out[img] = qd


@wp.kernel
def accumulate_speed(body_qd: wp.array(dtype=wp.spatial_vector), ped_first_body: wp.array2d(dtype=wp.int32),
                     weight: float, speed_sum: wp.array(dtype=float)):
    w, i = wp.tid()
    v = wp.spatial_top(body_qd[ped_first_body[w, i]])
    wp.atomic_add(speed_sum, w, weight * wp.sqrt(v[0] * v[0] + v[1] * v[1] + 1.0e-12))


# ---------------------------------------------------------------------------------------------- model
@dataclass
class CorridorSetup:
    densities_ppm2: tuple[float, ...] = DEFAULT_DENSITIES
    width_m: float = 3.0
    length_m: float = 8.0
    warmup_s: float = 2.0
    measure_s: float = 2.0
    truncation_s: float = 0.1     # backpropagation window (see PeriodicCorridor.simulate)
    seed: int = 0

    def validate(self):
        if not self.densities_ppm2:
            raise ConfigError("densities: at least one density is needed")
        for d in self.densities_ppm2:
            if not (math.isfinite(d) and 0.1 <= d <= 3.0):
                raise ConfigError(f"density {d!r} is out of range; allowed [0.1, 3.0] persons/m^2")
        for name, v, lo, hi in (("width_m", self.width_m, 1.0, 20.0), ("length_m", self.length_m, 4.0, 100.0),
                                ("warmup_s", self.warmup_s, 0.0, 60.0), ("measure_s", self.measure_s, 0.1, 60.0),
                                ("truncation_s", self.truncation_s, 0.01, 60.0)):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"{name}={v!r} is out of range; allowed [{lo}, {hi}]")


class PeriodicCorridor:
    """The differentiable point-pedestrian corridor, one world per density (see the module docstring)."""

    def __init__(self, setup: CorridorSetup, crowd: CrowdConfig | None = None, device: str = "cpu"):
        from warpcrowd.differentiable import enable_gradients

        setup.validate()
        enable_gradients(extra_modules=[sys.modules[__name__]])
        self.setup, self.device = setup, device
        self.crowd = crowd or CrowdConfig()
        self.mass = PedestrianBodyConfig().mass_kg
        self.robot = RobotConfig()
        self.sf_params = kcrowd.params_from_config(self.crowd, self.mass, self.robot.radius_m)
        self.dt = 1.0 / PhysicsConfig().physics_hz
        rng = np.random.default_rng(setup.seed)
        area = setup.width_m * setup.length_m
        counts = [max(2, int(round(d * area))) for d in setup.densities_ppm2]
        self.N = N = len(counts)
        self.P = P = max(counts)
        self.counts = np.array(counts)
        self.density = self.counts / area                     # exact (rounded to whole people)
        S = 3 * P                                             # slots: people, images at +L, images at -L
        nb = S + 1                                            # + a robot parked far away
        first = np.arange(N)[:, None] * nb + np.arange(S)[None, :]
        active = np.zeros((N, S), np.int32)
        q = np.zeros((N * nb, 7), np.float32)
        q[:, 6] = 1.0
        q[:, 2] = 0.9
        qd = np.zeros((N * nb, 6), np.float32)
        direction = np.zeros((N, S), np.int32)
        L, Wd = setup.length_m, setup.width_m
        for w, n in enumerate(counts):
            active[w, :n] = active[w, P:P + n] = active[w, 2 * P:2 * P + n] = 1
            pts = self._spawn(rng, n, L, Wd)
            d = np.where(pts[:, 1] < 0.0, 1, -1)             # right-hand lanes: y < 0 walks +x
            for i in range(n):
                for k, shift in enumerate((0.0, L, -L)):
                    b = first[w, k * P + i]
                    q[b, :2] = (pts[i, 0] + shift, pts[i, 1])
                    qd[b, 0] = 1.2 * d[i]
                    direction[w, k * P + i] = d[i]
            for k in range(3):                                # unused slots: far away (inactive anyway)
                for i in range(n, P):
                    q[first[w, k * P + i], :2] = (1000.0 + i, 1000.0 * (k + 1))
            q[w * nb + S, :2] = (0.0, 500.0)
        dev = device
        A = lambda a, dt: wp.array(a, dtype=dt, device=dev)  # noqa: E731
        self.q0, self.qd0 = q, qd
        self.first = A(first.astype(np.int32), wp.int32)
        # no robot in this model: everyone ignores it (FLAG_INATTENTIVE), walkers only (no FLAG_STANDING)
        self.active = A(active, wp.int32)
        self.flags = A(np.full((N, S), int(kcrowd.FLAG_INATTENTIVE), np.int32), wp.int32)
        self.direction = A(direction, wp.int32)
        # right-hand lanes, as spawned above, whatever crowd.traffic_side says: the mirror image of this corridor
        # is the left-hand one, with the same speeds, so the fit does not depend on the side
        self.lane_side = wp.ones(N, dtype=float, device=dev)
        self.robot_body = A((np.arange(N) * nb + S).astype(np.int32), wp.int32)
        axis = np.tile(np.array([-1.0e3, 0.0, 1.0e3, 0.0], np.float32), (N, S, 1))   # no turning round
        self.stream = A(axis, wp.vec4)
        t = 0.1
        box_pose = np.tile(np.array([[0.0, Wd / 2 + t / 2, 0.0], [0.0, -Wd / 2 - t / 2, 0.0]], np.float32), (N, 1, 1))
        box_half = np.tile(np.array([[1.0e3, t / 2, 1.25]], np.float32), (N, 2, 1))
        self.box_pose, self.box_half = A(box_pose, wp.vec3), A(box_half, wp.vec3)
        z = rng.standard_normal((N, S)).astype(np.float32)
        self.z = A(z, float)
        self.ref = A(weidmann_speed_mps(self.density).astype(np.float32), float)
        self.n_warm = int(round(setup.warmup_s / self.dt))
        self.n_meas = int(round(setup.measure_s / self.dt))

    @staticmethod
    def _spawn(rng, n, L, W, clearance=0.25, spacing=0.42):
        """n points in the corridor at least ``spacing`` apart (periodic in x), by rejection sampling."""
        pts = []
        tries = 0
        while len(pts) < n:
            p = rng.uniform([-L / 2, -W / 2 + clearance], [L / 2, W / 2 - clearance])
            tries += 1
            ok = True
            for q in pts:
                dx = abs(p[0] - q[0])
                dx = min(dx, L - dx)
                if dx * dx + (p[1] - q[1]) ** 2 < spacing * spacing:
                    ok = False
                    break
            if ok:
                pts.append(p)
            if tries > 200000:
                raise ConfigError(f"cannot place {n} people {spacing} m apart in a {L} x {W} m corridor")
        return np.array(pts, np.float32)

    def simulate(self, params_np, requires_grad: bool = True):
        """Run warm-up + measurement; returns (loss, mean speed per density, d loss / d params or None).

        Truncated backpropagation: the measurement window is cut into chunks of ``truncation_s``, each
        recorded on its own tape from its (constant) start state; the gradient is the sum of the chunks'
        gradients. Through a dense crowd's stiff contacts the exact long-horizon gradient grows
        exponentially (x1e4 after 1 s at 1.6 p/m^2, measured), while over 0.1 s it matches finite differences.
        """
        dev, N, P, c = self.device, self.N, self.P, self.crowd
        S = 3 * P
        rg = requires_grad
        params = wp.array(np.asarray(params_np, np.float32), dtype=float, device=dev, requires_grad=rg)
        fit = wp.zeros(3, dtype=float, device=dev, requires_grad=rg)
        v0 = wp.zeros((N, S), dtype=float, device=dev, requires_grad=rg)
        param_tape = wp.Tape()
        with param_tape:
            wp.launch(fit_param_slice, dim=3, inputs=[params], outputs=[fit], device=dev)
            wp.launch(desired_speeds, dim=(N, P), inputs=[params, self.z, c.desired_speed_std_mps,
                                                          c.desired_speed_min_mps, c.desired_speed_max_mps],
                      outputs=[v0], device=dev)
        q = wp.array(self.q0, dtype=wp.transform, device=dev)
        qd = wp.array(self.qd0, dtype=wp.spatial_vector, device=dev)
        direction = wp.clone(self.direction)
        lateral = wp.zeros((N, S), dtype=float, device=dev)
        chunk = max(1, int(round(self.setup.truncation_s / self.dt)))
        chunks = []                                           # (tape, speed sum of the chunk)
        tape, speed = None, None
        for k in range(self.n_warm + self.n_meas):
            measuring = k >= self.n_warm
            if measuring and (k - self.n_warm) % chunk == 0:
                tape = wp.Tape()
                speed = wp.zeros(N, dtype=float, device=dev, requires_grad=rg)
                chunks.append((tape, speed))
                q = wp.clone(q, requires_grad=rg)             # the chunk's start state: a constant
                qd = wp.clone(qd, requires_grad=rg)
            rec = rg and measuring
            with tape if measuring else _NoTape():
                goal = wp.zeros((N, S), dtype=wp.vec2, device=dev, requires_grad=rec)
                drive = wp.zeros((N, P), dtype=wp.spatial_vector, device=dev, requires_grad=rec)
                q1 = wp.zeros_like(q, requires_grad=rec)      # the parked robot's row stays 0 (never read)
                qd1 = wp.zeros_like(qd, requires_grad=rec)
                wp.launch(kcrowd.update_goals, dim=(N, P), device=dev, inputs=[
                    q, self.first, self.active, self.flags, self.stream, lateral, direction,
                    c.goal_reached_radius_m, self.lane_side], outputs=[goal])
                wp.launch(kcrowd.social_force_fit, dim=(N, P), device=dev, inputs=[
                    q, qd, self.first, self.active, self.flags, goal, v0, self.robot_body, self.box_pose,
                    self.box_half, fit, self.sf_params], outputs=[drive])
                wp.launch(integrate_periodic, dim=(N, P), device=dev, inputs=[
                    q, qd, self.first, drive, P, self.mass, self.dt, self.setup.length_m], outputs=[q1, qd1])
                q, qd = q1, qd1
                if measuring:
                    # unused slots of a sparse world add 0 (their speed is 0): divided by its count below
                    wp.launch(accumulate_speed, dim=(N, P), device=dev, inputs=[qd, self.first, 1.0 / self.n_meas],
                              outputs=[speed])
        total = sum(sp.numpy().astype(np.float64) for _, sp in chunks)
        v = total / self.counts
        ref = self.ref.numpy().astype(np.float64)
        err = (v - ref) / ref
        L = float(np.mean(err * err))
        grad = None
        if rg:
            seed = (2.0 * err / ref / N / self.counts).astype(np.float32)     # d L / d (chunk speed sum)
            for t, sp in chunks:
                t.backward(grads={sp: wp.array(seed, dtype=float, device=dev)})
            param_tape.backward(grads={fit: wp.clone(fit.grad), v0: wp.clone(v0.grad)})
            grad = params.grad.numpy().astype(np.float64).copy()
        return L, v.astype(np.float32), grad


class _NoTape:
    """Stands in for the tape during the warm-up (nothing recorded)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


# ---------------------------------------------------------------------------------------------- fit
def clip_params(theta):
    return np.array([np.clip(t, *BOUNDS[n]) for t, n in zip(theta, PARAM_NAMES)], np.float64)


def fit(corridor: PeriodicCorridor, theta0, iterations: int = 30, lr: float = 0.05, progress=None):
    """Adam on log(theta); returns a history of (theta, loss, speeds) per evaluated iterate."""
    theta = clip_params(np.asarray(theta0, np.float64))
    phi = np.log(theta)
    m = np.zeros(4)
    s = np.zeros(4)
    b1, b2, eps = 0.9, 0.999, 1e-8
    history = []
    for it in range(iterations + 1):
        L, v, g = corridor.simulate(np.exp(phi).astype(np.float32), requires_grad=it < iterations)
        if not np.isfinite(L):
            raise RuntimeError(f"calibration diverged at iteration {it} (loss {L}); lower --lr")
        history.append(dict(iteration=it, params=dict(zip(PARAM_NAMES, np.exp(phi).tolist())), loss=L,
                            speed_mps=v.tolist()))
        if progress is not None:
            progress(it, L)
        if it == iterations:
            break
        g_phi = g * np.exp(phi)                               # d L / d log(theta)
        g_phi = np.where(np.isfinite(g_phi), g_phi, 0.0)
        m = b1 * m + (1 - b1) * g_phi
        s = b2 * s + (1 - b2) * g_phi * g_phi
        step = lr * (m / (1 - b1 ** (it + 1))) / (np.sqrt(s / (1 - b2 ** (it + 1))) + eps)
        lo = np.log([BOUNDS[n][0] for n in PARAM_NAMES])
        hi = np.log([BOUNDS[n][1] for n in PARAM_NAMES])
        phi = np.clip(phi - step, lo, hi)
    best = min(history, key=lambda h: h["loss"])
    return best, history


def plot(path, corridor: PeriodicCorridor, before, after, title=""):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rho = np.linspace(0.3, 2.2, 200)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(rho, weidmann_speed_mps(rho), "k-", label="Weidmann (1993)")
    ax.plot(corridor.density, before["speed_mps"], "s--", color="C3", label=f"before (loss {before['loss']:.4f})")
    ax.plot(corridor.density, after["speed_mps"], "o-", color="C0", label=f"after (loss {after['loss']:.4f})")
    ax.set_xlabel("density [persons / m$^2$]")
    ax.set_ylabel("mean walking speed [m/s]")
    ax.set_ylim(0.0, 1.8)
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse(argv=None):
    from warpcrowd.cli import StrictParser

    p = StrictParser(prog="python -m warpcrowd.calibrate", description=__doc__.split("\n\n")[0],
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="JSON config to write ({'crowd': {...}, 'meta': {...}})")
    p.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N")
    p.add_argument("--iterations", type=int, default=30, help="gradient steps (default 30)")
    p.add_argument("--plot", default=None, help="PNG: simulated vs Weidmann speed, before and after")
    p.add_argument("--lr", type=float, default=0.05, help="Adam step on log-parameters (default 0.05)")
    p.add_argument("--densities", type=float, nargs="+", default=list(DEFAULT_DENSITIES), help="persons/m^2")
    p.add_argument("--width_m", type=float, default=CorridorSetup.width_m)
    p.add_argument("--length_m", type=float, default=CorridorSetup.length_m)
    p.add_argument("--warmup_s", type=float, default=CorridorSetup.warmup_s)
    p.add_argument("--measure_s", type=float, default=CorridorSetup.measure_s)
    p.add_argument("--truncation_s", type=float, default=CorridorSetup.truncation_s,
                   help="backpropagation window [s] (default 0.1)")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse(argv)
    if args.iterations < 0 or args.iterations > 10000:
        raise ConfigError(f"--iterations={args.iterations} is out of range; allowed [0, 10000]")
    if not (math.isfinite(args.lr) and 0.0 < args.lr <= 1.0):
        raise ConfigError(f"--lr={args.lr} is out of range; allowed (0, 1]")
    from warpcrowd.device import check_device_name

    check_device_name(args.device)
    if os.path.isdir(args.out):
        raise ConfigError(f"--out {args.out!r} is a directory; give a .json file")
    wp.config.quiet = True
    setup = CorridorSetup(densities_ppm2=tuple(args.densities), width_m=args.width_m, length_m=args.length_m,
                          warmup_s=args.warmup_s, measure_s=args.measure_s, truncation_s=args.truncation_s,
                          seed=args.seed)
    corridor = PeriodicCorridor(setup, device=args.device)
    base = CrowdConfig()
    theta0 = [getattr(base, n) for n in PARAM_NAMES]
    from tqdm import tqdm

    bar = tqdm(total=args.iterations + 1, desc="calibrate", unit="it", dynamic_ncols=True, file=sys.stdout)

    def progress(it, L):
        bar.set_postfix(loss=f"{L:.5f}")
        bar.update(1)

    t0 = time.time()
    best, history = fit(corridor, theta0, args.iterations, args.lr, progress)
    bar.close()
    wall = time.time() - t0
    before = history[0]
    crowd = {n: float(best["params"][n]) for n in PARAM_NAMES}
    CrowdConfig(**crowd)                                      # the fitted values are a valid config
    record = {
        "crowd": crowd,
        "meta": {
            "what": "crowd parameters fitted to Weidmann (1993) by gradient descent (warpcrowd.calibrate)",
            "command": "python -m warpcrowd.calibrate " + " ".join(sys.argv[1:] if argv is None else argv),
            "date": datetime.datetime.now().isoformat(timespec="seconds"),
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, device {args.device}",
            "model": "point pedestrians, social_force_fit (same function as social_force), semi-implicit Euler "
                     "at 100 Hz, periodic corridor, bidirectional right-hand lanes",
            "setup": {"densities_ppm2": corridor.density.tolist(), "people": corridor.counts.tolist(),
                      "width_m": setup.width_m, "length_m": setup.length_m, "warmup_s": setup.warmup_s,
                      "measure_s": setup.measure_s, "truncation_s": setup.truncation_s, "seed": setup.seed,
                      "iterations": args.iterations, "lr": args.lr},
            "reference_mps": weidmann_speed_mps(corridor.density).tolist(),
            "before": before, "after": best, "wall_s": wall,
            "loss_history": [h["loss"] for h in history],
        },
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(record, f, indent=1)
    print(f"loss {before['loss']:.5f} -> {best['loss']:.5f} (iteration {best['iteration']}); {wall:.1f} s")
    for n in PARAM_NAMES:
        print(f"  crowd.{n}: {before['params'][n]:.4g} -> {crowd[n]:.4g}")
    print(f"wrote {args.out}")
    if args.plot:
        plot(args.plot, corridor, before, best, title=f"periodic {setup.length_m:g} m x {setup.width_m:g} m corridor, "
             f"point pedestrians, {args.iterations} Adam steps")
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    from warpcrowd.cli import run_main

    sys.exit(run_main(main))
