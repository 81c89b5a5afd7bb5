"""Markdown table of evaluation results (success, time to completion, goal rate per bin) from eval JSONs.

    python benchmarks/results_table.py benchmarks/results/eval/*.json
"""
import json
import sys


def row(label, bins):
    cells = []
    for b in ("<1.0", "=1.0", ">1.0"):
        s = bins[b]
        t = "–" if s.get("time_mean_s") is None else f"{s['time_mean_s']:.2f} ({s['time_std_s']:.2f})" \
            if s.get("time_std_s") is not None else f"{s['time_mean_s']:.2f}"
        cells.append(f"{100 * s['success']:.0f} % / {t} / {100 * s['goal_rate']:.0f} %")
    return f"| {label} | " + " | ".join(cells) + " |"


def main(paths):
    print("| method | <1.0 p/m² | =1.0 p/m² | >1.0 p/m² |")
    print("| --- | --- | --- | --- |")
    print("| paper (360 trials, IsaacGym) | 96 % / 11.28 (2.32) / – | 90 % / 13.25 (5.37) / – | 73 % / 16.32 (6.94) / – |")
    for p in paths:
        d = json.load(open(p))
        m = d["meta"]
        label = f"{m.get('method', p)} ({m.get('num_trials', len(d['trials']))} trials, {m.get('device', '')})"
        print(row(label, d["summary"]["bins"]))


if __name__ == "__main__":
    main(sys.argv[1:])
