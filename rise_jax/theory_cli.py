"""``rise-jax check-gains``: Lemma 2 / Theorem 2 gain conditions for a scenario and uncertainty set.

Writes DIR/check.json (per channel: gains, sups of |N_d| and |N_d'|, required Lambda_3,
margin, pass/fail; and the settings) and DIR/nd.png (|N_d,i(t)| of each channel's worst
draw against Lambda_3,i and the required bound), and prints the table. Exit code 0
whether or not the conditions hold (it is a report); 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def add_parser(subparsers) -> argparse.ArgumentParser:
    from rise_jax.cli import _add_common, _positive_float

    p = subparsers.add_parser(
        "check-gains", help="evaluate Lemma 2 / Theorem 2 gain conditions over uncertainty draws -> check.json, nd.png"
    )
    _add_common(p)
    p.add_argument("--gains", default=None, help="RISE gains JSON (default: Table I)")
    p.add_argument("--draws", type=int, default=32, help="uncertainty draws")
    p.add_argument("--distribution", choices=("uniform", "normal", "scale"), default="uniform")
    p.add_argument("--com-offset", type=float, default=0.0, help="m, size of the link CoM offsets of the draws")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-step", type=_positive_float, default=0.01, help="s, spacing of the time grid")
    p.add_argument("--out", required=True, help="output folder")
    return p


def run(args) -> int:
    from rise_jax.cli import UsageError, load_problem

    if args.draws < 1:
        raise UsageError(f"--draws must be >= 1, got {args.draws}")
    if args.distribution == "uniform" and not 0 <= args.uncertainty < 1:
        raise UsageError(f"--uncertainty must be in [0, 1) for uniform draws, got {args.uncertainty}")
    # The uncertainty here is the sampler's; load_problem's simulate-style scaling is unused.
    model, nominal, scenario, gains, settings = load_problem(args, "rise", warn=False)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from rise_jax.theory import check_conditions, nd_for_draws
    from rise_jax.uncertainty import UncertaintySpec, sample_draws

    try:
        spec = UncertaintySpec(distribution=args.distribution, magnitude=args.uncertainty, com_offset=args.com_offset)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.time_step > settings.duration:
        raise UsageError(f"--time-step {args.time_step} is longer than the duration {settings.duration} s")
    draws = sample_draws(jax.random.PRNGKey(args.seed), nominal, scenario.disturbance, spec, jnp.arange(args.draws))
    times = np.arange(0.0, settings.duration + 0.5 * args.time_step, args.time_step)
    start = time.perf_counter()
    n_d, n_d_dot = jax.block_until_ready(nd_for_draws(model, nominal, scenario.reference, draws, times))
    wall = time.perf_counter() - start
    n_d, n_d_dot = np.asarray(n_d), np.asarray(n_d_dot)
    if not (np.all(np.isfinite(n_d)) and np.all(np.isfinite(n_d_dot))):
        raise UsageError("N_d is not finite on this trajectory (roll/pitch at the Euler singularity?)")
    checks = check_conditions(gains, n_d, n_d_dot, model.n_joints)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "channels": [dict(c._asdict(), passed=c.passed) for c in checks],
        "all_passed": all(c.passed for c in checks),
        "failed": [f"{c.subsystem}:{c.channel}" for c in checks if not c.passed],
        "gains_file": args.gains,
        "scenario": args.scenario,
        "disturbance": not args.no_disturbance,
        "uncertainty": {"distribution": spec.distribution, "magnitude": spec.magnitude, "com_offset": spec.com_offset},
        "draws": args.draws,
        "seed": args.seed,
        "duration_s": settings.duration,
        "time_step_s": args.time_step,
        "wall_time_s": wall,
        "definition": "N_d = d/dt[(m_d - m_hat_d) q_d'' + f_d - f_hat_d]; required Lambda_3 = max over draws of "
        "sup_t|N_d| + sup_t|N_d'| / Lambda_2 (Lemma 2); theorem2: 2 Lambda_2 > 1",
    }
    (out / "check.json").write_text(json.dumps(doc, indent=2) + "\n")
    plot_nd(times, n_d, checks, out / "nd.png", title=f"scenario {args.scenario}, {spec.distribution} {spec.magnitude}")
    print(format_table(checks))
    print(f"{sum(c.passed for c in checks)}/{len(checks)} channels meet all conditions; {args.draws} draws, "
          f"{len(times)} times, {wall:.1f} s -> {out}")  # fmt: skip
    return 0


def format_table(checks) -> str:
    head = (f"{'channel':<10} {'Lambda2':>8} {'Lambda3':>9} {'sup|Nd|':>9} {'sup|Nd.|':>9} {'required':>9} "
            f"{'margin':>9}  lemma2 thm2 pos")  # fmt: skip
    rows = [head]
    for c in checks:
        flags = " ".join("pass" if f else "FAIL" for f in (c.lemma2, c.theorem2, c.positive))
        rows.append(
            f"{c.subsystem + ':' + c.channel:<10} {c.lambda2:>8.3g} {c.lambda3:>9.4g} {c.sup_nd:>9.4g} "
            f"{c.sup_nd_dot:>9.4g} {c.required_lambda3:>9.4g} {c.margin:>+9.3g}  {flags}"
        )
    return "\n".join(rows)


def plot_nd(times, n_d, checks, png: Path, title: str = "") -> None:
    """|N_d,i(t)| of each channel's worst draw with Lambda_3,i and the Lemma 2 bound."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 4
    rows = -(-len(checks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), sharex=True, squeeze=False)
    for k, (ax, c) in enumerate(zip(axes.flat, checks)):
        floor = 1e-4 * max(c.lambda3, c.required_lambda3)  # log axis: |N_d| ~ 0 drawn at the floor
        worst = np.maximum(np.abs(n_d[c.worst_draw, :, k]), floor)
        ax.semilogy(times, worst, color="C0", lw=1, label="|N_d| (worst draw)")
        ax.axhline(c.lambda3, color="C2" if c.lemma2 else "C3", lw=1.5, label="Lambda_3")
        ax.axhline(max(c.required_lambda3, floor), color="k", ls="--", lw=1, label="required (Lemma 2)")
        ax.set_title(f"{c.subsystem}:{c.channel} (Lemma 2 {'pass' if c.lemma2 else 'FAIL'})", fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(checks):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)", fontsize=8)
    axes.flat[0].legend(fontsize=6)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    """Standalone entry (``python -m rise_jax.theory_cli ...``), same exit codes as ``rise-jax``."""
    from rise_jax.cli import UsageError, _Parser

    parser = _Parser(prog="rise-jax")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    add_parser(sub)
    args = parser.parse_args(["check-gains", *(sys.argv[1:] if argv is None else argv)])
    try:
        return run(args)
    except UsageError as exc:
        print(f"rise-jax check-gains: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
