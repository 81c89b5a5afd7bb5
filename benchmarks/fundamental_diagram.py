"""The crowd's fundamental diagram: mean walking speed against density, simulated vs Weidmann (1993).

One CrowdWorld holds one world per density (0.25 to 2.0 p/m^2 by default) in a 4 m x 12 m corridor:
walkers only, two opposing streams in right-hand lanes that turn round at the ends, the robot parked
outside. After a warm-up, speed and density are measured in the middle 6 m of the corridor (away from
the turning zones) and compared with Weidmann's relation v = 1.34 (1 - exp(-1.913 (1/rho - 1/5.4))) m/s
(Weidmann, U., "Transporttechnik der Fussgaenger", Schriftenreihe IVT 90, ETH Zurich, 1993), at the
density measured in that window. The set-up is tests/physics_fixtures.measure_fundamental_diagram, the
same one tests/test_crowd.py checks at 0.5, 1.0 and 1.6 p/m^2.

    python benchmarks/fundamental_diagram.py --device cpu
    python benchmarks/fundamental_diagram.py --unordered        # random initial directions (no lanes)

Success looks like: a table of density, measured density, speed, Weidmann's speed and their ratio (within
0.8 to 1.2), benchmarks/results/fundamental_diagram_cpu.png (points on the reference curve, inside the
20 % band) and the same numbers in benchmarks/results/fundamental_diagram_cpu.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import warp as wp  # noqa: E402

wp.config.enable_backward = False
wp.config.quiet = True

import physics_fixtures as F  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--densities", type=float, nargs="+", default=[0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0])
    ap.add_argument("--warmup_s", type=float, default=3.0)
    ap.add_argument("--measure_s", type=float, default=5.0)
    ap.add_argument("--width_m", type=float, default=4.0)
    ap.add_argument("--length_m", type=float, default=12.0)
    ap.add_argument("--unordered", action="store_true", help="random initial walking directions (no lanes)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu", help="only 'cpu' is wired here (tests/physics_fixtures.DEV)")
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "fundamental_diagram_cpu"))
    args = ap.parse_args(argv)
    if args.device != "cpu":
        F.DEV = args.device

    from tqdm import tqdm
    bar = tqdm(total=1, desc="control steps", unit="step")

    def progress(k, n):
        bar.total = n
        bar.n = k
        bar.refresh()

    t0 = time.time()
    res = F.measure_fundamental_diagram(args.densities, width_m=args.width_m, length_m=args.length_m,
                                        warmup_s=args.warmup_s, measure_s=args.measure_s,
                                        ordered_lanes=not args.unordered, seed=args.seed, progress=progress)
    bar.close()
    wall = time.time() - t0
    nominal_ref = F.weidmann_speed_mps(res["nominal_ppm2"])
    print(f"{'rho':>6} {'measured':>9} {'speed':>7} {'Weidmann':>9} {'ratio':>6} {'W(nominal)':>11} {'ratio':>6}  people")
    for i in range(len(res["nominal_ppm2"])):
        print(f"{res['nominal_ppm2'][i]:6.2f} {res['local_ppm2'][i]:9.2f} {res['speed_mps'][i]:7.3f} "
              f"{res['weidmann_mps'][i]:9.3f} {res['speed_mps'][i] / res['weidmann_mps'][i]:6.3f} "
              f"{nominal_ref[i]:11.3f} {res['speed_mps'][i] / nominal_ref[i]:6.3f}  {res['num_peds'][i]}")
    print(f"blow-ups {res['blowups']}, {wall:.1f} s wall clock")

    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    record = {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "command": " ".join([os.path.relpath(__file__, ROOT)] + (argv if argv is not None else sys.argv[1:])),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, device {F.DEV}",
        "setup": {k: v for k, v in vars(args).items() if k != "out"},
        "reference": "Weidmann 1993, v = 1.34 (1 - exp(-1.913 (1/rho - 1/5.4))) m/s, at the measured density",
        "wall_s": wall,
        **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in res.items()},
    }
    with open(args.out + ".json", "w") as f:
        json.dump(record, f, indent=1)
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: no plot")
        return 0
    rho = np.linspace(0.2, 2.6, 200)
    ref = F.weidmann_speed_mps(rho)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(rho, ref, "k-", label="Weidmann (1993)")
    ax.fill_between(rho, 0.8 * ref, 1.2 * ref, color="0.85", label="+-20 %")
    ax.plot(res["local_ppm2"], res["speed_mps"], "o", color="C0", label="simulated (measured density)")
    for x0, x1, v in zip(res["nominal_ppm2"], res["local_ppm2"], res["speed_mps"]):
        ax.plot([x0, x1], [v, v], ":", color="C0", lw=0.8)
    ax.plot(res["nominal_ppm2"], res["speed_mps"], "x", color="C1", label="simulated (nominal density)")
    ax.set_xlabel("density [persons / m$^2$]")
    ax.set_ylabel("mean walking speed [m/s]")
    ax.set_ylim(0.0, 1.6)
    ax.set_title(f"{args.width_m:g} m x {args.length_m:g} m corridor, bidirectional"
                 f"{', unordered start' if args.unordered else ', lanes'}")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out + ".png", dpi=120)
    print(f"wrote {args.out}.png and {args.out}.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
