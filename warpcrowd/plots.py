"""Figures of evaluation results (matplotlib, Agg backend, PNG) from ``train/eval.py --out`` JSON files.

* ``success_time_vs_density.png``: success rate and time to completion (mean +- sigma over the trials that
  reached the goal) per density level, one line per method, the paper's Table 1 bins as grey marks.
* ``force_distribution.png``: histogram of per-trial peak contact forces per method, 130 N threshold line.
* ``trajectory.png``: top-down view of one trial (the JSON's ``example_trajectory``): hallway boxes, A*
  path, goal, robot trajectory (footprints at start and end) and the people's trajectories.

    python -m warpcrowd.plots results_a.json results_b.json --out plots/ [--labels A B]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

PAIN_THRESHOLD_N = 130.0
# Table 1 bins drawn at representative densities (<1.0 spans 0.0-0.8, >1.0 spans 1.2-1.6)
_PAPER_X = {"<1.0": 0.4, "=1.0": 1.0, ">1.0": 1.4}


def load_results(path: str) -> dict:
    with open(path) as f:
        return json.load(f)


def _label(res: dict, i: int) -> str:
    return (res.get("meta") or {}).get("method") or f"run {i}"


def _levels(res: dict):
    lv = res["summary"]["levels"]
    keys = sorted(lv, key=float)
    return [float(k) for k in keys], [lv[k] for k in keys]


def _save(fig, path: str) -> str:
    fig.tight_layout()
    tmp = f"{path}.{os.getpid()}.tmp.png"
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def plot_success_time(results: Sequence[dict], labels: Sequence[str], path: str) -> str:
    """Success rate [%] and time to completion [s] vs density [persons/m^2], one line per method."""
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4))
    for res, lab in zip(results, labels):
        x, s = _levels(res)
        ax0.plot(x, [100 * v["success"] if v["success"] is not None else np.nan for v in s], "o-", label=lab)
        m = np.array([v["time_mean_s"] if v["time_mean_s"] is not None else np.nan for v in s], float)
        sd = np.array([v["time_std_s"] if v["time_std_s"] is not None else 0.0 for v in s], float)
        ax1.errorbar(x, m, yerr=sd, fmt="o-", capsize=3, label=lab)
    paper = (results[0].get("paper_table1") if results else None) or {}
    for b, p in paper.items():
        ax0.plot([_PAPER_X[b]], [100 * p["success"]], "s", color="0.5", ms=7)
        ax1.errorbar([_PAPER_X[b]], [p["time_mean_s"]], yerr=[p["time_std_s"]], fmt="s", color="0.5", capsize=3)
    if paper:
        ax0.plot([], [], "s", color="0.5", label="paper (Table 1 bins)")
    ax0.set_xlabel("crowd density [persons/m$^2$]")
    ax0.set_ylabel("success (130 N never exceeded) [%]")
    ax0.set_ylim(-5, 105)
    ax0.grid(alpha=0.3)
    ax0.legend(fontsize=8)
    ax1.set_xlabel("crowd density [persons/m$^2$]")
    ax1.set_ylabel("time to completion [s] (mean $\\pm\\sigma$, goal reached)")
    ax1.grid(alpha=0.3)
    return _save(fig, path)


def plot_force_distribution(results: Sequence[dict], labels: Sequence[str], path: str) -> str:
    """Histogram of per-trial peak contact forces [N] with the 130 N threshold."""
    fig, ax = plt.subplots(figsize=(6, 4))
    allf = [np.array([t["peak_force_N"] for t in r["trials"]], float) for r in results]
    hi = max([PAIN_THRESHOLD_N * 1.5] + [float(f.max()) for f in allf if len(f)])
    bins = np.linspace(0.0, hi * 1.02, 31)
    for f, lab in zip(allf, labels):
        ax.hist(f, bins=bins, histtype="step", linewidth=1.5, label=f"{lab} (n={len(f)})")
    ax.axvline(PAIN_THRESHOLD_N, color="r", ls="--", label="130 N (ISO/TS 15066 lower leg)")
    ax.set_xlabel("per-trial peak contact force [N]")
    ax.set_ylabel("trials")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _box_polygon(cx, cy, hx, hy, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    pts = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
    return [(cx + c * x - s * y, cy + s * x + c * y) for x, y in pts]


def plot_trajectory(example: dict, path: str, title: str = "") -> str:
    """Top-down view of one trial (an ``example_trajectory`` record)."""
    fig, ax = plt.subplots(figsize=(7, 6))
    for b in example["boxes"]:
        ax.add_patch(Polygon(_box_polygon(b[0], b[1], b[2], b[3], b[4]), closed=True, fc="0.75", ec="0.4"))
    pth = np.asarray(example["path"], float)
    ax.plot(pth[:, 0], pth[:, 1], "--", color="tab:green", lw=1.2, label="A* path (empty map)")
    g = example["goal"]
    ax.add_patch(Circle(g, example["goal_radius_m"], fc="none", ec="tab:green", lw=1.2))
    peds = example.get("pedestrians_xy") or []
    for k, tr in enumerate(peds):
        tr = np.asarray(tr, float)
        ax.plot(tr[:, 0], tr[:, 1], color="tab:orange", lw=0.7, alpha=0.7, label="people" if k == 0 else None)
        ax.add_patch(Circle(tr[-1], example["pedestrian_radius_m"], fc="tab:orange", alpha=0.35, ec="none"))
    rxy = np.asarray(example["robot_xy"], float)
    ax.plot(rxy[:, 0], rxy[:, 1], color="tab:blue", lw=2.0, label="robot")
    for p, a in ((rxy[0], 0.25), (rxy[-1], 0.6)):
        ax.add_patch(Circle(p, example["robot_radius_m"], fc="tab:blue", alpha=a, ec="tab:blue"))
    if example.get("violation_time_s") is not None:
        ax.plot([rxy[-1, 0]], [rxy[-1, 1]], "rx", ms=12, mew=2, label=f"violation ({example.get('failure_cause')})")
    allpts = [rxy, pth] + [np.asarray(t, float) for t in peds]
    bb = np.asarray(example["boxes"], float)
    if len(bb):
        allpts.append(bb[:, :2])
    xy = np.concatenate(allpts)
    lo, hi = xy.min(0) - 1.0, xy.max(0) + 1.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    outcome = "success" if example.get("success") else "violation"
    ax.set_title(title or (f"trial {example['trial']}: {example['layout_name']}, {example['density']:.1f} p/m$^2$, "
                           f"{outcome}{', goal reached' if example.get('reached_goal') else ''}"), fontsize=9)
    ax.legend(fontsize=8, loc="best")
    return _save(fig, path)


def write_plots(results: Sequence[dict], out_dir: str, labels: Sequence[str] | None = None) -> list[str]:
    """All figures for ``results`` (result dicts as written by train/eval.py) into ``out_dir``; their paths."""
    if not results:
        raise ValueError("no results to plot")
    os.makedirs(out_dir, exist_ok=True)
    labels = list(labels) if labels else [_label(r, i) for i, r in enumerate(results)]
    if len(labels) != len(results):
        raise ValueError(f"{len(labels)} labels for {len(results)} result files")
    paths = [plot_success_time(results, labels, os.path.join(out_dir, "success_time_vs_density.png")),
             plot_force_distribution(results, labels, os.path.join(out_dir, "force_distribution.png"))]
    for i, (r, lab) in enumerate(zip(results, labels)):
        ex = r.get("example_trajectory")
        if ex:
            name = "trajectory.png" if len(results) == 1 else f"trajectory_{i}.png"
            paths.append(plot_trajectory(ex, os.path.join(out_dir, name),
                                         title=f"{lab}: trial {ex['trial']}, {ex['layout_name']}, "
                                               f"{ex['density']:.1f} p/m$^2$"))
    return paths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m warpcrowd.plots", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)
    p.add_argument("results", nargs="+", help="results JSON files from train/eval.py --out")
    p.add_argument("--out", required=True, help="output folder for the PNG files")
    p.add_argument("--labels", nargs="+", default=None, help="one label per results file (default: the method)")
    args = p.parse_args(argv)
    try:
        results = [load_results(f) for f in args.results]
        paths = write_plots(results, args.out, args.labels)
    except (OSError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
