"""Pool paired comparisons made on independent pairs of training runs: one recipe change tested at several
training seeds, each seed's run against its own twin (the same recipe without the change, the same seed).

    python benchmarks/pool_pairs.py benchmarks/results/eval/h100_queue_attention/yield/compare_lane_tight_critatt_vs_lane_tight.json \
        benchmarks/results/eval/h100_queue_attention/yield/compare_lane_tight_critatt_s1_vs_lane_tight_s1.json

Each input is a ``benchmarks/compare.py --out`` report. Per bin, and over all bins ("all"), the trials each side
alone won are summed over the reports, and the difference is (A only - B only) / trials with an exact McNemar p
on the sums: under "the change does nothing" every discordant trial of every pair is a fair coin, so the sums are
Binomial(A only + B only, 1/2) whichever pair they came from. The test treats trials as the unit; two training
runs are two draws of the training process, so a pooled p says how sure the trials make the difference for these
runs, and the per-pair rows say whether the runs agree. The last column takes the pairs as the unit instead: the
exact sign-flip p of the mean per-pair difference (warpcrowd.stats.sign_flip_p), which counts the training draw's
own spread and cannot go below 2 / 2^pairs (0.125 for four pairs): a recipe change is settled for the recipe, not
only for these runs, where both are small. No bootstrap interval: the reports keep counts, not
trials. The pairs must share no side: two runs each against the same reference count the reference's trials
twice and are not independent, so reports that share an A or a B file are refused, as are reports on different
keys or bins.
"""
import argparse
import datetime
import json
import pathlib
import shlex
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from warpcrowd.stats import mcnemar_exact_p, sign_flip_p  # noqa: E402


def load_report(path: str) -> dict:
    try:
        with open(path) as f:
            d = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"error: {path}: not a readable compare.py report ({e})")
    if not (isinstance(d, dict) and isinstance(d.get("bins"), dict) and "a" in d and "b" in d):
        raise SystemExit(f"error: {path}: not a compare.py report (expected 'a', 'b' and 'bins'; "
                         "write one with benchmarks/compare.py --out)")
    return d


def pool(reports: list[dict]) -> dict:
    """Per bin and "all": summed n, a_only, b_only, the pooled difference and its exact McNemar p, each report's own
    difference (``per_pair``), their mean and its sign-flip p over pairs (``pairs_mean``, ``pairs_sign_flip_p``)."""
    bins = list(reports[0]["bins"])
    for r in reports[1:]:
        if r["key"] != reports[0]["key"] or list(r["bins"]) != bins:
            raise SystemExit(f"error: the reports compare different things: key {reports[0]['key']!r} bins {bins} "
                             f"against key {r['key']!r} bins {list(r['bins'])}")
    out = {}
    for b in bins + ["all"]:
        rows = [[x for k, x in r["bins"].items() if b in ("all", k)] for r in reports]
        n, ao, bo = (sum(x[f] for row in rows for x in row) for f in ("n", "a_only", "b_only"))
        per_pair = [sum(x["a_only"] - x["b_only"] for x in row) / sum(x["n"] for x in row) for row in rows]
        out[b] = {"n": n, "a_only": ao, "b_only": bo, "diff": (ao - bo) / n, "mcnemar_p": mcnemar_exact_p(ao, bo),
                  "per_pair": per_pair, "pairs_mean": sum(per_pair) / len(per_pair),
                  "pairs_sign_flip_p": sign_flip_p(per_pair)}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reports", nargs="+", help="compare.py --out reports, one per pair of training runs")
    ap.add_argument("--out", help="write the pooled numbers as JSON here")
    args = ap.parse_args(argv)
    reports = [load_report(p) for p in args.reports]
    seen = {}
    for path, r in zip(args.reports, reports):
        for side in ("a", "b"):
            for f in r[side]:
                if f in seen:
                    raise SystemExit(f"error: {path} and {seen[f]} both use {f}: the pairs are not independent "
                                     "(a pair given twice, or two runs against one reference)")
            seen.update({f: path for f in r[side]})
    res = pool(reports)
    print(f"{len(reports)} pairs pooled; {reports[0]['key']}, A - B\n")
    print("| bin | trials | A - B (each pair) | won by A only / B only | McNemar p (trials) | sign-flip p (pairs) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for b, r in res.items():
        each = " / ".join(f"{100 * d:+.1f}" for d in r["per_pair"])
        p = f"{r['mcnemar_p']:.3f}" if r["mcnemar_p"] >= 0.001 else "< 0.001"
        print(f"| {b} | {r['n']} | {100 * r['diff']:+.1f} ({each}) | {r['a_only']} / {r['b_only']} | {p} "
              f"| {r['pairs_sign_flip_p']:.3f} |")
    if args.out:
        cards = sorted({src.get("card") or src.get("device") or "?" for r in reports
                        for side in ("a", "b") for src in r.get("meta", {}).get(side, [])})
        meta = {"command": "python benchmarks/pool_pairs.py " + shlex.join(sys.argv[1:] if argv is None else argv),
                "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "cards": cards}   # where the pooled evaluations ran (each compare.py report names its inputs' cards)
        json.dump({"meta": meta, "reports": args.reports, "key": reports[0]["key"], "bins": res},
                  open(args.out, "w"), indent=1)
    return res


if __name__ == "__main__":
    main()
