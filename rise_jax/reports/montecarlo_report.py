"""Monte Carlo reports: summary.json blocks, draws.csv rows and the error histograms.

Compute lives in :mod:`rise_jax.batch.montecarlo`; everything here reads a finished
:class:`~rise_jax.batch.montecarlo.MonteCarloResult` and names its numbers through the one
schema of :mod:`rise_jax.loop.metrics`.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from pathlib import Path

import numpy as np

from rise_jax.batch.montecarlo import MonteCarloResult
from rise_jax.batch.statistics import describe, rare_event_view, summarize
from rise_jax.files.output_files import write_figure, write_json, write_text
from rise_jax.loop import metrics as schema
from rise_jax.loop.rollout import OK, STATUS_NAMES, SimSettings
from rise_jax.scenarios.references import disturbance_channel_names

HISTOGRAM = "final_rms_error.png"
_INERTIA_ENTRIES = (("xx", 0, 0), ("yy", 1, 1), ("zz", 2, 2), ("xy", 0, 1), ("xz", 0, 2), ("yz", 1, 2))


# The errors whose tail the rare-event view reports: controllable, tool point, true CoM.
TAIL_METRICS = (schema.HEADLINE, schema.TOOL_ERROR, schema.TRUE_ERROR)


def summarize_draws(controller: str, status, failure_step, values: dict, settings: SimSettings, tolerances=None,
                    confidence=0.95, target_failure_rate=None) -> dict:  # fmt: skip
    """summary.json block of one controller from its (N,) per-draw columns (schema: docs/cli.md).

    ``values``: :func:`rise_jax.loop.metrics.per_draw`'s columns. Statistics of the error
    metrics are over successful draws; ``tolerances`` maps names of
    :data:`rise_jax.loop.metrics.SCALAR_METRICS` to thresholds (``statistics.summarize``).
    ``rare_events`` holds the failure rate's exact upper bound and the tail (p99, p99.9,
    failed draws counting as the worst) of :data:`TAIL_METRICS`.
    """
    status = np.asarray(status)
    ok = status == OK
    out = {"controller": controller}
    out.update(summarize(ok, values, tolerances, confidence))
    out["status_counts"] = {name: int(np.sum(status == code)) for code, name in enumerate(STATUS_NAMES)}
    out["failure_time_s"] = describe(np.asarray(failure_step)[~ok] * settings.control_period)
    tails = {name: values[name] for name in TAIL_METRICS if name in values}
    out["rare_events"] = rare_event_view(ok, tails, confidence, target_failure_rate)
    return out


def summarize_result(result: MonteCarloResult, settings: SimSettings, tolerances=None, confidence=0.95,
                     target_failure_rate=None) -> dict:  # fmt: skip
    """:func:`summarize_draws` of a finished :class:`MonteCarloResult`, with its timing."""
    m = result.metrics
    out = summarize_draws(result.controller, m.status, m.failure_step, schema.per_draw(m, settings), settings,
                          tolerances, confidence, target_failure_rate)  # fmt: skip
    out.update(
        wall_time_s=result.wall_time_s,
        compile_time_s=result.compile_time_s,
        run_time_s=result.run_time_s,
        draws_per_second=result.draws_per_second,
        devices=result.n_devices,
        chunk=result.chunk,
    )
    return out


def settings_dict(settings: SimSettings) -> dict:
    """The rollout settings a summary records (enough to reproduce it)."""
    return {
        "duration_s": settings.duration,
        "dt_s": settings.dt,
        "control_every": settings.control_every,
        "final_window_s": settings.final_window,
        "max_position_error_m": settings.max_position_error if math.isfinite(settings.max_position_error) else None,
        "saturate": settings.saturate,
        "control": dataclasses.asdict(settings.controller_settings),
        "realism": settings.realism.name,  # the vehicle's profile: a certificate names what it certifies
    }


def draws_table(result: MonteCarloResult, model, settings: SimSettings, disturbance: bool = False, pattern=None):
    """(header, rows) of draws.csv: one row per draw -- its sampled plant, then its results.

    Parameters are the TRUE values of the draw (kg, kg m^2, m). ``disturbance=True``
    adds the true disturbance's non-zero offsets, amplitudes and phases: the terms that
    are non-zero in ``pattern`` (the nominal disturbance, so that every chunk of a run has
    the same columns), or when None in any of these draws. Final-window metrics of a draw
    that failed before the window starts are left empty. ``result``: anything with the
    ``controller``, ``indices``, ``draws`` and ``metrics`` of a
    :class:`~rise_jax.batch.montecarlo.MonteCarloResult` (a chunk's result too).
    """
    m, p = result.metrics, result.draws.params
    status = np.asarray(m.status)
    step = np.asarray(m.failure_step)
    cols: list[tuple[str, np.ndarray]] = [
        ("status", np.array([STATUS_NAMES[s] for s in status])),
        ("failure_step", step),
        ("failure_time_s", np.where(status == OK, np.nan, step * settings.control_period)),
    ]
    cols += list(schema.per_draw(m, settings).items())
    cols += schema.per_axis_columns(m, settings, model.n_joints)
    bodies = [("base", p.base_mass, p.base_inertia)] + [
        (f"link{i + 1}", p.link_mass[:, i], p.link_inertia[:, i]) for i in range(model.n_joints)
    ]
    for body, mass, inertia in bodies:
        cols.append((f"{body}_mass_kg", mass))
        cols += [(f"{body}_inertia_{e}_kgm2", np.asarray(inertia)[:, a, b]) for e, a, b in _INERTIA_ENTRIES]
    for i in range(model.n_joints):
        cols += [(f"link{i + 1}_com_{a}_m", np.asarray(p.link_com)[:, i, j]) for j, a in enumerate("xyz")]
    if disturbance:
        cols += _disturbance_columns(result.draws.disturbance, model.n_joints, pattern)
    header = ["controller", "draw"] + [name for name, _ in cols]
    rows = []
    for r in range(len(result.indices)):
        row = [result.controller, int(result.indices[r])]
        for _, v in cols:
            x = v[r]
            if isinstance(x, (str, np.str_)):
                row.append(str(x))
            elif np.issubdtype(np.asarray(x).dtype, np.integer):
                row.append(int(x))
            else:
                row.append("" if not np.isfinite(x) else repr(float(x)))
        rows.append(row)
    return header, rows


def _disturbance_columns(d, n_joints: int, pattern=None) -> list:
    offset, amp, phase = np.asarray(d.offset), np.asarray(d.amplitude), np.asarray(d.phase)
    if pattern is None:
        offset_on, amp_on = np.any(offset != 0, axis=0), np.any(amp != 0, axis=0)
    else:
        offset_on, amp_on = np.asarray(pattern.offset) != 0, np.asarray(pattern.amplitude) != 0
    cols = []
    for c, channel in enumerate(disturbance_channel_names(n_joints)):
        if offset_on[c]:
            cols.append((f"disturbance_{channel}_offset", offset[:, c]))
        for k in range(amp.shape[2]):
            if amp_on[c, k]:
                cols.append((f"disturbance_{channel}_term{k + 1}_amplitude", amp[:, c, k]))
                cols.append((f"disturbance_{channel}_term{k + 1}_phase_rad", phase[:, c, k]))
    return cols


def csv_text(rows, header=None) -> str:
    """draws.csv text of ``rows`` (after ``header`` when given)."""
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer)
    if header is not None:
        writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def write_summary(out: Path, summary: dict, values: dict, ok: dict, settings: SimSettings,
                  tolerance: float | None = None, title: str = "") -> None:  # fmt: skip
    """summary.json and the histogram PNG from each controller's per-draw columns, each atomically."""
    window = min(settings.final_window, settings.duration)
    plot_histograms(values, ok, out / HISTOGRAM, window, tolerance=tolerance, title=title)
    write_json(out / "summary.json", summary)


def write_report(out: Path, summary: dict, results, model, settings: SimSettings, disturbance: bool,
                 tolerance: float | None = None, title: str = "") -> None:  # fmt: skip
    """summary.json, draws.csv (rows of every controller) and the histogram PNG, each atomically."""
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer)
    for i, result in enumerate(results):
        header, rows = draws_table(result, model, settings, disturbance=disturbance)
        if i == 0:
            writer.writerow(header)
        writer.writerows(rows)
    write_text(out / "draws.csv", buffer.getvalue())
    values = {r.controller: schema.per_draw(r.metrics, settings) for r in results}
    ok = {r.controller: np.asarray(r.metrics.status) == OK for r in results}
    write_summary(out, summary, values, ok, settings, tolerance, title)


def plot_histograms(values: dict, ok: dict, path, window_s: float, tolerance=None, title: str = "") -> None:
    """Final-window RMS CoM errors per controller, in mm on a shared log axis.

    Two histograms per panel: the controllable error (p̂_c − p_d) and the true error
    (p_c − p_d); the dotted line is the median of the offset floor |p_c − p̂_c|.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = ((schema.HEADLINE, "estimated CoM (controllable)", "tab:blue"), (schema.TRUE_ERROR, "true CoM", "tab:orange"))
    good = {c: {k: 1e3 * np.asarray(v[k])[np.asarray(ok[c])] for k, _, _ in kinds + ((schema.FLOOR, "", ""),)}
            for c, v in values.items()}  # fmt: skip
    pooled = np.concatenate([g[k][np.isfinite(g[k]) & (g[k] > 0)] for g in good.values() for k, _, _ in kinds] + [np.zeros(0)])
    lo, hi = (pooled.min(), pooled.max()) if pooled.size else (1e-1, 1e2)
    if hi <= lo * 1.01:
        lo, hi = lo / 1.5, hi * 1.5
    bins = np.geomspace(lo, hi, 31)
    fig, axes = plt.subplots(1, len(values), figsize=(4.6 * len(values), 3.8), sharex=True, sharey=True, squeeze=False)
    for ax, (controller, g) in zip(axes[0], good.items()):
        n = int(np.asarray(ok[controller]).size)
        k = int(np.sum(ok[controller]))
        for name, label, color in kinds:
            x = g[name][np.isfinite(g[name])]
            if x.size:
                ax.hist(np.clip(x, lo, hi), bins=bins, color=color, alpha=0.55, label=f"{label}: median {np.median(x):.3g} mm")
        floor = g[schema.FLOOR][np.isfinite(g[schema.FLOOR])]
        if floor.size and np.median(floor) > 0:
            ax.axvline(np.median(floor), color="k", lw=1, ls=":", label=f"offset floor median {np.median(floor):.3g} mm")
        if tolerance is not None:
            ax.axvline(1e3 * tolerance, color="tab:red", lw=1.2, label=f"tolerance {1e3 * tolerance:.3g} mm")
        ax.set_xscale("log")
        ax.set_title(f"{controller}: {k}/{n} ok" + (f", {n - k} failed" if n > k else ""))
        ax.set_xlabel(f"RMS CoM error over the final {window_s:g} s [mm]")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    axes[0, 0].set_ylabel("draws")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    write_figure(path, fig, dpi=110)
    plt.close(fig)
