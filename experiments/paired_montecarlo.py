"""Two Monte Carlo runs of the same draws compared draw by draw, over the draws where both succeed.

Two ``rise-jax montecarlo`` runs with the same seed, uncertainty and scenario fly the same
plants (draw i is ``fold_in(PRNGKey(seed), i)``); this pairs their ``draws.csv`` rows by
draw and reports, over the draws where both are "ok", the medians and 95th percentiles of
each error and their ratio (B over A), with each run's success count:

    python -m experiments.paired_montecarlo RUN_A RUN_B [--out paired.json]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

ERRORS = ("final_rms_com_estimate_error_norm_m", "final_rms_ee_error_norm_m", "final_rms_position_error_norm_m",
          "final_rms_com_offset_norm_m")  # fmt: skip


def _rows(run: Path) -> dict[int, dict]:
    with open(run / "draws.csv", newline="") as f:
        return {int(row["draw"]): row for row in csv.DictReader(f)}


def _quantile(values: list[float], q: float) -> float:
    """Linear-interpolation quantile (numpy's default) of a non-empty list."""
    s = sorted(values)
    position = q * (len(s) - 1)
    low, high = math.floor(position), math.ceil(position)
    return s[low] + (s[high] - s[low]) * (position - low)


def compare(run_a: Path, run_b: Path) -> dict:
    a, b = _rows(run_a), _rows(run_b)
    if set(a) != set(b):
        raise ValueError(f"{run_a} and {run_b} hold different draws; run both with the same --draws and --first-draw")
    both = [i for i in sorted(a) if a[i]["status"] == "ok" and b[i]["status"] == "ok"]
    out = {"draws": len(a), "ok_a": sum(r["status"] == "ok" for r in a.values()),
           "ok_b": sum(r["status"] == "ok" for r in b.values()), "ok_both": len(both), "errors": {}}  # fmt: skip
    for name in ERRORS:
        if not both:
            break
        va, vb = [float(a[i][name]) for i in both], [float(b[i][name]) for i in both]
        stats = {"median_a": _quantile(va, 0.5), "median_b": _quantile(vb, 0.5),
                 "p95_a": _quantile(va, 0.95), "p95_b": _quantile(vb, 0.95)}  # fmt: skip
        stats["median_ratio_b_over_a"] = stats["median_b"] / stats["median_a"]
        stats["p95_ratio_b_over_a"] = stats["p95_b"] / stats["p95_a"]
        out["errors"][name] = stats
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_a", type=Path)
    p.add_argument("run_b", type=Path)
    p.add_argument("--out", type=Path, default=None, help="write the comparison as JSON")
    args = p.parse_args(argv)
    result = compare(args.run_a, args.run_b)
    print(f"{result['draws']} draws: A ok {result['ok_a']}, B ok {result['ok_b']}, both {result['ok_both']}")
    for name, s in result["errors"].items():
        print(f"{name}: median A {1e3 * s['median_a']:.3f} mm, B {1e3 * s['median_b']:.3f} mm (B/A "
              f"{s['median_ratio_b_over_a']:.2f}); p95 A {1e3 * s['p95_a']:.3f} mm, B {1e3 * s['p95_b']:.3f} mm "
              f"(B/A {s['p95_ratio_b_over_a']:.2f})")  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
