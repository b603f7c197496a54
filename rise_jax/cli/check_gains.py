"""``rise-jax check-gains``: Lemma 2 / Theorem 2 gain conditions for a scenario and uncertainty
set, the sampled loop's control-rate factors, and its eigenvalues on the vehicle.

Writes check.json (per channel: gains, sups of |N_d| and |N_d'|, required Lambda_3,
margin, pass/fail; per coordinate: the largest control-rate factor over the draws; the
sampled loop's growth rate per draw under ``--realism`` (rise_jax.analysis.sampled_loop); and
the settings) and nd.png (|N_d,i(t)| of each channel's worst draw against Lambda_3,i and
the required bound), and prints both tables. Exit code 0 whether or not the conditions
hold (it is a report); 2 on bad input. N_d depends only on the reference and the plant;
the control-rate factor (rise_jax.analysis.control_rate) depends on the control period
(--dt x --control-every).
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.cli import common
from rise_jax.loop.realism import load_realism, realism_for_key
from rise_jax.analysis.control_rate import CONTROL_RATE_LIMIT, coordinate_names, make_rate_factors
from rise_jax.controllers import ControlSettings
from rise_jax.scenarios.references import Scenario
from rise_jax.loop.rollout import SimSettings
from rise_jax.analysis.sampled_loop import make_loop_spectrum, windows_over
from rise_jax.files.output_files import write_figure, write_json
from rise_jax.analysis.theory import check_conditions, nd_for_draws
from rise_jax.batch.uncertainty import sample_draws


def add_arguments(p) -> None:
    common.add_problem_flags(p)
    common.add_sampling_flags(p, draws_default=32)
    p.add_argument("--gains", default=None, help="RISE gains JSON (default: Table I)")
    p.add_argument("--time-step", type=common.positive_float, default=0.01, help="s, spacing of the time grid")
    p.add_argument("--dt", type=common.time_step, default=1e-3, help="plant RK4 step, s (the control-rate check)")
    p.add_argument("--control-every", type=common.positive_int, default=1,
                   help="plant steps per control period (the control-rate check)")  # fmt: skip
    common.add_realism_flag(p)
    p.add_argument("--stability-every", type=common.positive_float, default=0.25,
                   help="s between the sampled-loop analysis windows along the trajectory (from t = 0; at most 64)")
    common.add_output_flags(p)


MAX_DRAWS = 100_000  # draws are evaluated one after another; beyond this a run takes days


def prepare(args):
    if args.draws > MAX_DRAWS:
        raise common.UsageError(
            f"--draws {args.draws}: check-gains evaluates the draws one after another; give at most {MAX_DRAWS}"
        )
    model, nominal, scenario, duration = common.load_problem(args)
    duration = args.duration or duration
    gains = common.load_gains(args, "rise", model, nominal)
    spec = common.uncertainty_spec(args)
    if args.time_step > duration:
        raise common.UsageError(f"--time-step {args.time_step} is longer than the duration {duration} s")
    period = args.dt * args.control_every
    if period > 0.1:
        raise common.UsageError(f"control period --dt x --control-every = {period:g} s is longer than 0.1 s")
    realism = common.usage(load_realism, args.realism)
    control = common.usage(ControlSettings, **common.gains_control(args))  # the command filter the gains fly with
    settings = common.usage(SimSettings, duration=duration, dt=args.dt, control_every=args.control_every, record=False,
                            realism=realism, control=control)  # fmt: skip
    n_times = int(duration / args.time_step) + 1
    if n_times > 1_000_000:
        raise common.UsageError(f"--time-step {args.time_step} gives {n_times} times; use a coarser grid")

    def work(out: Path) -> int:
        draws = sample_draws(jax.random.PRNGKey(args.seed), nominal, scenario.disturbance, spec, jnp.arange(args.draws))
        times = np.arange(0.0, duration + 0.5 * args.time_step, args.time_step)
        common.say("compiling…")
        start = time.perf_counter()
        n_d, n_d_dot = jax.block_until_ready(nd_for_draws(model, nominal, scenario.reference, draws, times))
        wall = time.perf_counter() - start
        n_d, n_d_dot = np.asarray(n_d), np.asarray(n_d_dot)
        if not (np.all(np.isfinite(n_d)) and np.all(np.isfinite(n_d_dot))):
            raise common.UsageError("N_d is not finite on this trajectory (roll/pitch at the Euler singularity?)")
        checks = check_conditions(gains, n_d, n_d_dot, model.n_joints)
        axes = (0, None, None, Scenario(reference=None, disturbance=0))  # each draw's plant and disturbance
        rate = jax.jit(jax.vmap(make_rate_factors(model, "rise", settings), in_axes=axes))
        batched = scenario._replace(disturbance=draws.disturbance)
        factors = np.max(np.asarray(rate(draws.params, nominal, gains, batched)), axis=0)
        growth, by_time, starts, window, flown = sampled_loop_growth(model, settings, args.stability_every, draws, nominal,
                                                             gains, batched)  # fmt: skip
        names = coordinate_names(model.n_joints)
        doc = {
            "channels": [dict(c._asdict(), passed=c.passed) for c in checks],
            "all_passed": all(c.passed for c in checks),
            "failed": [f"{c.subsystem}:{c.channel}" for c in checks if not c.passed],
            "control_rate": {
                "period_s": settings.control_period,
                "limit": CONTROL_RATE_LIMIT,
                "max_factor_over_draws": dict(zip(names, factors.tolist())),
                "above_limit": [n for n, c in zip(names, factors) if c > CONTROL_RATE_LIMIT],
                "definition": "c_j = -h dqdd_j/dqd_j at t = 0 (h: control period; velocity gain / true inertia "
                "x h): above 1 one period overshoots a velocity error, above 2 the sampled loop chatters",
            },
            "sampled_loop": {
                "realism": realism.name,
                "period_s": settings.control_period,
                "window_periods": window,
                "window_starts_s": starts.tolist(),
                "growth_rate_per_draw": growth.tolist(),
                "max_growth_rate_by_window": by_time.tolist(),
                "max_growth_rate": float(np.max(growth)),
                "flights_reaching_every_window": int(np.sum(flown)),
                "stable_draws": int(np.sum(growth < 0)),
                "definition": "sigma = ln rho(Phi) / (N h): Phi the closed loop's Jacobian over N control periods "
                "from each window start (plant, controller, observer and actuator states; rise_jax.analysis.sampled_loop); "
                "> 0: small errors grow; per draw the largest over the windows, nan where the flight failed first",
            },
            "gains_file": args.gains,
            "scenario": args.scenario,
            "disturbance": not args.no_disturbance,
            "uncertainty": {"distribution": spec.distribution, "magnitude": spec.magnitude, "com_offset": spec.com_offset},
            "draws": args.draws,
            "seed": args.seed,
            "duration_s": duration,
            "time_step_s": args.time_step,
            "wall_time_s": wall,
            "definition": "N_d = d/dt[(m_d - m_hat_d) q_d'' + f_d - f_hat_d]; required Lambda_3 = max over draws of "
            "sup_t|N_d| + sup_t|N_d'| / Lambda_2 (Lemma 2); theorem2: 2 Lambda_2 > 1",
        }
        write_json(out / "check.json", doc)
        plot_nd(times, n_d, checks, out / "nd.png", title=f"scenario {args.scenario}, {spec.distribution} {spec.magnitude}")
        print(format_table(checks))
        print(format_rate_table(names, factors, settings.control_period))
        print(format_growth(growth, by_time, starts, flown, realism.name, settings.control_period, window))
        print(f"{sum(c.passed for c in checks)}/{len(checks)} channels meet all conditions; {args.draws} draws, "
              f"{len(times)} times, {wall:.1f} s -> {out}")  # fmt: skip
        return 0

    return work


def sampled_loop_growth(model, settings, every, draws, nominal, gains, batched):
    """(growth rate per draw (B,), largest per window (T,), window starts (T,), window length, whether
    each draw's flight reached every window (B,)): the sampled loop's slowest mode on each draw's
    vehicle along the trajectory."""
    spectrum = make_loop_spectrum(model, "rise", settings, every=every, count=windows_over(settings, every))

    # nominal and gains are arguments, not constants of the program: one compilation serves
    # every gains file on the same model and settings.
    def one(params, nominal, gains, scenario, key):
        vehicle = realism_for_key(settings.realism, model, params.base_mass.dtype, key)
        return spectrum(params, nominal, gains, scenario, key, realism_params=vehicle)

    axes = (0, None, None, Scenario(reference=None, disturbance=0), 0)
    result = jax.jit(jax.vmap(one, in_axes=axes))(draws.params, nominal, gains, batched, draws.noise_key)
    rates = np.asarray(result.growth_rates)  # (B, T), nan after a flight failed
    by_time = np.max(np.where(np.isnan(rates), -np.inf, rates), axis=0)
    flown = ~np.isnan(rates).any(axis=1)
    return np.asarray(result.growth_rate), by_time, np.asarray(result.times)[0], int(np.asarray(result.window).ravel()[0]), flown


def format_growth(growth, by_time, starts, flown, realism: str, period: float, window: int) -> str:
    stable = int(np.sum(growth < 0))
    failed = int(np.sum(~flown))
    # A local screen about each window's operating point, not a flight: gains whose linearised
    # loop grows at some window can still fly every draw (docs/theory.md), so the line says
    # "grows", a property of the linearisation, and points to the flights.
    verdict = ("decays on every draw" if stable == len(growth) else
               f"grows on {len(growth) - stable} draws (linearised screen; fly them with montecarlo)")  # fmt: skip
    if failed:
        verdict += f"; {failed} flights failed before the last window"
    worst = int(np.argmax(by_time))
    return (f"sampled loop ({realism}, period {period:g} s, {window}-period windows at {len(starts)} times "
            f"0-{starts[-1]:g} s): slowest mode's growth rate max {np.max(growth):+.3g} /s (at t = "
            f"{starts[worst]:g} s), median {np.median(growth):+.3g} /s over {len(growth)} draws; {verdict}")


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


def format_rate_table(names, factors, period: float) -> str:
    """The largest control-rate factor per coordinate, flagged above the limit and above 2."""
    rows = [f"control rate (period {period:g} s): largest factor c over the draws; > {CONTROL_RATE_LIMIT:g} "
            "overshoots a velocity error every period, > 2 chatters"]  # fmt: skip
    for name, c in zip(names, factors):
        flag = "CHATTERS" if c > 2 else ("over" if c > CONTROL_RATE_LIMIT else "ok")
        rows.append(f"  {name:<8} {c:>8.3f}  {flag}")
    return "\n".join(rows)


def plot_nd(times, n_d, checks, png: Path, title: str = "") -> None:
    """|N_d,i(t)| of each channel's worst draw with Lambda_3,i and the Lemma 2 bound."""
    import matplotlib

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
    write_figure(png, fig, dpi=110)
    plt.close(fig)


COMMAND = common.Command(
    name="check-gains",
    help="evaluate Lemma 2 / Theorem 2 gain conditions over uncertainty draws -> check.json, nd.png",
    description=__doc__,
    add_arguments=add_arguments,
    prepare=prepare,
)
