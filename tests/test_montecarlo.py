"""Monte Carlo batches: vmap == loop, chunking, divergent draws, sharding.

Short horizons (0.3 s) and tiny batches; the compiled batch rollout is shared by the
module (compile is the expensive part). float64 throughout.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

import rise_jax
from rise_jax.batch.montecarlo import make_batch_rollout, padded_chunk, run_montecarlo
from rise_jax.batch.uncertainty import UncertaintySpec, make_batch_sampler
from rise_jax.controllers.gains import default_gains
from rise_jax.loop.metrics import SCALAR_METRICS, TRUE_ERROR, per_draw, rollout_dict
from rise_jax.loop.rollout import OK, STATUS_NAMES, SimSettings, make_rollout
from rise_jax.reports.montecarlo_report import draws_table, summarize_result
from rise_jax.scenarios.references import Scenario, paper_scenario

# Shared with tests/test_montecarlo_cli.py (same compiled program -> persistent-cache hit).
DURATION, CHUNK, N_DRAWS, SEED = 0.3, 4, 6, 42
SPEC = UncertaintySpec("uniform", 0.3, com_offset=0.005, disturbance_amplitude=0.2, disturbance_phase=0.3)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def problem():
    model, nominal = rise_jax.paper_model()
    settings = SimSettings(duration=DURATION, record=False)
    return model, nominal, default_gains("rise"), paper_scenario(2), settings


@pytest.fixture(scope="module")
def runner(problem):
    model, _, _, _, settings = problem
    return make_batch_rollout(model, "rise", settings)


@pytest.fixture(scope="module")
def mc6(problem, runner):
    """6 draws in chunks of 4 (the second chunk padded with 2 draws that are dropped)."""
    model, nominal, gains, scenario, settings = problem
    key = jax.random.PRNGKey(SEED)
    return run_montecarlo(
        model, "rise", nominal, gains, scenario, SPEC, key, N_DRAWS, settings, CHUNK, batch_rollout=runner
    )


def _row(tree, i):
    return jax.tree.map(lambda x: np.asarray(x)[i], tree)


def _assert_trees_equal(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)


def test_result_shape_and_timing(problem, mc6):
    """Shapes, the timing identities, and the draws' values against SPEC: masses and principal
    moments within +-30 % of nominal (the paper's inertias are diagonal, so the draws stay
    diagonal), link CoMs within +-5 mm, disturbance amplitudes and offsets within +-20 %,
    phases within +-0.3 rad; every draw different, every run ok from start to end."""
    _, nominal, _, scenario, _ = problem
    assert mc6.chunk == CHUNK and mc6.n_devices == 1 and mc6.controller == "rise"
    assert np.asarray(mc6.metrics.status).shape == (N_DRAWS,)
    assert np.asarray(mc6.draws.params.link_inertia).shape == (N_DRAWS, 2, 3, 3)
    np.testing.assert_array_equal(mc6.indices, np.arange(N_DRAWS))
    assert mc6.compile_time_s > 0 and mc6.run_time_s > 0
    assert mc6.wall_time_s == pytest.approx(mc6.compile_time_s + mc6.run_time_s, rel=1e-9)
    assert mc6.draws_per_second == pytest.approx(N_DRAWS / mc6.run_time_s, rel=1e-12)

    p, tol = mc6.draws.params, 1e-6  # errors are drawn in float32
    for true, nom in ((p.base_mass, nominal.base_mass), (p.link_mass, nominal.link_mass)):
        ratio = np.asarray(true) / np.asarray(nom)
        assert np.all(np.abs(ratio - 1.0) <= 0.3 + tol) and np.unique(ratio).size == ratio.size
    for true, nom in ((p.base_inertia, nominal.base_inertia), (p.link_inertia, nominal.link_inertia)):
        true, nom = np.asarray(true), np.broadcast_to(np.asarray(nom), np.shape(true))
        diag = np.diagonal(true, axis1=-2, axis2=-1)
        np.testing.assert_allclose(true - diag[..., None] * np.eye(3), 0.0, atol=1e-12)  # still diagonal
        nom_diag = np.diagonal(nom, axis1=-2, axis2=-1)
        moving = nom_diag > 0
        assert np.all(np.abs(diag[moving] / nom_diag[moving] - 1.0) <= 0.3 + tol)
        assert np.all(diag[~moving] == 0.0)  # link 2 stays a thin rod
    offset = np.asarray(p.link_com) - np.asarray(nominal.link_com)
    assert np.all(np.abs(offset) <= SPEC.com_offset * (1 + tol)) and np.max(np.abs(offset)) > 0.5 * SPEC.com_offset
    d, d0 = mc6.draws.disturbance, scenario.disturbance
    for true, nom in ((d.amplitude, d0.amplitude), (d.offset, d0.offset)):
        true, nom = np.asarray(true), np.broadcast_to(np.asarray(nom), np.shape(true))
        assert np.all(np.abs(true - nom) <= SPEC.disturbance_amplitude * np.abs(nom) * (1 + tol) + 1e-12)
        assert np.any(true != nom)
    phase_shift = np.asarray(d.phase) - np.asarray(d0.phase)
    assert np.all(np.abs(phase_shift) <= SPEC.disturbance_phase * (1 + tol)) and np.any(phase_shift != 0)

    m = mc6.metrics
    assert np.all(np.asarray(m.status) == OK) and np.all(np.asarray(m.failure_step) == -1)
    np.testing.assert_array_equal(m.completed_fraction, np.ones(N_DRAWS))
    assert np.all(np.asarray(m.min_thrust) > 0) and np.all(np.asarray(m.rms_position_error) > 0)
    assert np.unique(np.asarray(m.tracking_cost)).size == N_DRAWS  # each draw its own plant


def test_batch_equals_a_loop_of_single_rollouts(problem, mc6):
    """vmap over draws (chunked, padded) == one jitted rollout per draw, draw by draw (f64)."""
    model, nominal, gains, scenario, settings = problem
    single = jax.jit(make_rollout(model, "rise", settings))
    sampler = make_batch_sampler(nominal, scenario.disturbance, SPEC)
    _assert_trees_equal(mc6.draws, sampler(jax.random.PRNGKey(SEED), np.arange(N_DRAWS)))
    for i in range(N_DRAWS):
        draw = _row(mc6.draws, i)
        assert not np.allclose(draw.params.link_com, nominal.link_com)  # CoM offsets are on
        one = single(draw.params, nominal, gains, Scenario(scenario.reference, draw.disturbance)).metrics
        batch = _row(mc6.metrics, i)
        for name, a, b in zip(one._fields, one, batch):
            np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-14, err_msg=f"draw {i}, {name}")
        assert int(one.status) == int(batch.status) and int(one.failure_step) == int(batch.failure_step)
    # Draws differ from each other and from the nominal (the errors are really applied).
    masses = np.asarray(mc6.draws.params.base_mass)
    assert np.unique(masses).size == N_DRAWS and not np.any(masses == float(nominal.base_mass))


def test_chunk_split_and_key_type_do_not_change_results(problem, runner, mc6):
    """5 draws (a full chunk, then one draw padded with 3) and a typed key: the same bits as
    the first 5 of the 6-draw run (whose second chunk holds 2 draws). Both runs' chunks are
    CHUNK draws, so they run one compiled batch."""
    model, nominal, gains, scenario, settings = problem
    for key in (jax.random.PRNGKey(SEED), jax.random.key(SEED)):
        r5 = run_montecarlo(
            model, "rise", nominal, gains, scenario, SPEC, key, 5, settings, CHUNK, batch_rollout=runner
        )
        _assert_trees_equal(r5.metrics, jax.tree.map(lambda x: x[:5], mc6.metrics))
        _assert_trees_equal(r5.draws, jax.tree.map(lambda x: x[:5], mc6.draws))


def test_a_chunk_larger_than_the_run_simulates_no_padding(problem, runner, mc6):
    """4 draws with a chunk of 100 000: the batch is the 4 draws (padded to the devices), with
    the 6-draw run's bits. 4 draws: the batch size the module's runner has compiled."""
    model, nominal, gains, scenario, settings = problem
    r4 = run_montecarlo(model, "rise", nominal, gains, scenario, SPEC, jax.random.PRNGKey(SEED), 4, settings,
                        100_000, batch_rollout=runner)  # fmt: skip
    assert r4.chunk == padded_chunk(4, r4.n_devices) and len(np.asarray(r4.metrics.status)) == 4
    _assert_trees_equal(r4.metrics, jax.tree.map(lambda x: x[:4], mc6.metrics))


def test_divergent_draws_fail_alone(problem, runner, mc6):
    """Absurd errors in two draws of a chunk -- draw 3's link 1 x20 heavier, draw 1's link 2 x10 --
    make them fail mid-run (status + step); draws 0 and 2 are bit-for-bit unchanged. A
    non-physical draw (base inertia negated: M not positive definite) fails at step 0 as NaN."""
    model, nominal, gains, scenario, settings = problem
    draws = _row(mc6.draws, slice(0, 4))
    link_mass, base_inertia = draws.params.link_mass.copy(), draws.params.base_inertia.copy()
    link_mass[3, 0] *= 20.0
    link_mass[1, 1] *= 10.0
    base_inertia[1] *= -1.0
    bad = draws._replace(params=draws.params._replace(link_mass=link_mass))
    indefinite = draws._replace(params=draws.params._replace(base_inertia=base_inertia))
    broken = jax.tree.map(np.asarray, runner(indefinite, nominal, gains, scenario.reference))
    assert STATUS_NAMES[int(broken.status[1])] == "nan" and int(broken.failure_step[1]) == 0
    # No step was applied, but the (finite) step-0 command counts: thrust extremes are that one
    # command (a command with no finite value at all gives NaN, test_failure_status).
    assert np.isfinite(broken.min_thrust[1]) and broken.min_thrust[1] == broken.max_thrust[1] > 0
    assert float(broken.completed_fraction[1]) == 0.0
    as_json = rollout_dict(jax.tree.map(lambda x: x[1], broken), settings)
    json.dumps(as_json, allow_nan=False)  # strict JSON
    clean = jax.tree.map(np.asarray, runner(draws, nominal, gains, scenario.reference))
    mixed = jax.tree.map(np.asarray, runner(bad, nominal, gains, scenario.reference))
    _assert_trees_equal(clean, _row(mc6.metrics, slice(0, 4)))
    assert np.all(clean.status == OK)
    for i in (1, 3):
        status, step = int(mixed.status[i]), int(mixed.failure_step[i])
        assert STATUS_NAMES[status] in ("nan", "attitude-limit", "nonpositive-thrust", "tracking-lost")
        assert 0 < step < settings.n_steps  # fails mid-run, not at the start
        for field in mixed:
            assert np.all(np.isfinite(field[i]))  # metrics up to the failure, no NaN leak
        assert mixed.rms_position_error[i][0] > 0
    for i in (0, 2):
        _assert_trees_equal(_row(mixed, i), _row(clean, i))
    # The failures are accounted for in the summary and the table.
    result = mc6._replace(indices=np.arange(4), draws=bad, metrics=mixed)
    summary = summarize_result(result, settings)
    assert summary["successes"] == 2 and sum(summary["status_counts"].values()) == 4
    assert summary["status_counts"]["ok"] == 2
    steps = mixed.failure_step[[1, 3]] * settings.control_period
    assert summary["failure_time_s"]["max"] == pytest.approx(steps.max())
    assert summary["metrics"][TRUE_ERROR]["count"] == 2
    header, rows = draws_table(result, model, settings)
    row = dict(zip(header, rows[3]))
    assert row["status"] == STATUS_NAMES[int(mixed.status[3])] and row["failure_step"] == int(mixed.failure_step[3])
    assert row["link1_mass_kg"] == repr(float(link_mass[3, 0]))
    assert float(row["failure_time_s"]) == pytest.approx(mixed.failure_step[3] * settings.control_period)


def test_summary_and_table(problem, mc6):
    model, _, _, _, settings = problem
    summary = summarize_result(mc6, settings, {TRUE_ERROR: 0.01}, confidence=0.9)
    for key in ("draws", "successes", "success_rate", "success_ci", "confidence", "metrics", "wall_time_s",
                "draws_per_second", "status_counts", "tolerances"):  # fmt: skip
        assert key in summary
    assert set(summary["metrics"]) == set(SCALAR_METRICS)
    final = per_draw(mc6.metrics, settings)[TRUE_ERROR]
    assert summary["metrics"][TRUE_ERROR]["median"] == pytest.approx(np.median(final))
    assert summary["tolerances"][TRUE_ERROR]["successes"] == int(np.sum(final <= 0.01))
    # RMS of the error norm = sqrt of the sum of the per-axis mean squares.
    np.testing.assert_allclose(final, np.linalg.norm(np.asarray(mc6.metrics.final_rms_position_error), axis=1))
    json.dumps(summary)  # plain JSON types only
    header, rows = draws_table(mc6, model, settings, disturbance=True)
    assert len(rows) == N_DRAWS and len(set(header)) == len(header)
    first = dict(zip(header, rows[0]))
    assert first["controller"] == "rise" and first["draw"] == 0 and first["status"] == "ok"
    assert float(first["base_inertia_zz_kgm2"]) == float(mc6.draws.params.base_inertia[0, 2, 2])
    assert float(first["link2_com_x_m"]) == float(mc6.draws.params.link_com[0, 1, 0])
    assert float(first["disturbance_z_offset"]) == float(mc6.draws.disturbance.offset[0, 2])
    assert float(first[TRUE_ERROR]) == float(final[0])


def test_measurement_noise_uses_each_draws_own_key(problem, runner):
    """SimSettings.noise_*: every draw gets its own noise (same plant -> different results),
    drawn from its ``noise_key``: permuting the keys permutes the results, bit for bit."""
    model, nominal, gains, scenario, settings = problem
    noisy = make_batch_rollout(model, "rise", settings.replace(noise_q=1e-4, noise_qd=1e-3))
    same_plant = UncertaintySpec("scale", 0.0)  # every draw's plant is the nominal one
    sampler = make_batch_sampler(nominal, scenario.disturbance, same_plant)
    draws = jax.tree.map(np.asarray, sampler(jax.random.PRNGKey(1), np.arange(4)))
    _assert_trees_equal(_row(draws.params, 0), _row(draws.params, 3))
    metrics = jax.tree.map(np.asarray, noisy(draws, nominal, gains, scenario.reference))
    assert np.all(metrics.status == OK)
    assert np.unique(metrics.rms_attitude_error[:, 0]).size == 4
    order = np.array([2, 0, 3, 1])
    permuted = jax.tree.map(np.asarray, noisy(draws._replace(noise_key=draws.noise_key[order]), nominal, gains,
                                              scenario.reference))  # fmt: skip
    _assert_trees_equal(permuted, _row(metrics, order))
    # Without noise the same four plants give four identical results (the module's runner:
    # these settings without the noise, compiled for 4 draws).
    quiet = jax.tree.map(np.asarray, runner(draws, nominal, gains, scenario.reference))
    assert np.unique(quiet.rms_attitude_error[:, 0]).size == 1


def test_invalid_arguments(problem):
    model, nominal, gains, scenario, settings = problem
    with pytest.raises(ValueError, match="n_draws"):
        run_montecarlo(model, "rise", nominal, gains, scenario, SPEC, jax.random.PRNGKey(0), 0, settings)
    with pytest.raises(ValueError, match="chunk"):
        padded_chunk(0, 1)
    assert padded_chunk(3, 2) == 4 and padded_chunk(4, 2) == 4 and padded_chunk(5, 8) == 8


_SHARDED_SCRIPT = textwrap.dedent(
    """
    import sys
    import jax
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_compilation_cache_dir", sys.argv[2])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    import numpy as np
    import rise_jax
    from rise_jax.controllers.gains import default_gains
    from rise_jax.batch.montecarlo import make_batch_rollout, run_montecarlo
    from rise_jax.scenarios.references import paper_scenario
    from rise_jax.loop.rollout import SimSettings
    from rise_jax.batch.uncertainty import UncertaintySpec

    assert len(jax.devices()) == 2, jax.devices()
    model, nominal = rise_jax.paper_model()
    settings = SimSettings(duration={duration}, record=False)
    spec = UncertaintySpec("uniform", 0.3, com_offset=0.005, disturbance_amplitude=0.2, disturbance_phase=0.3)
    runner = make_batch_rollout(model, "rise", settings)
    gains, scenario = default_gains("rise"), paper_scenario(2)
    r = run_montecarlo(model, "rise", nominal, gains, scenario, spec, jax.random.PRNGKey({seed}), {n}, settings,
                       chunk=3, batch_rollout=runner)
    assert r.n_devices == 2 and r.chunk == 4, (r.n_devices, r.chunk)
    # The batch really is split: each device holds 2 of the 4 draws of a chunk.
    draws = jax.tree.map(lambda x: x[:4], r.draws)
    out = runner(draws, nominal, gains, scenario.reference)
    shards = out.status.addressable_shards
    assert len(shards) == 2 and {{s.data.shape for s in shards}} == {{(2,)}}, shards
    assert {{s.device for s in shards}} == set(jax.devices())
    np.savez(sys.argv[1], **{{f"m_{{k}}": np.asarray(v) for k, v in r.metrics._asdict().items()}},
             **{{f"p_{{k}}": np.asarray(v) for k, v in r.draws.params._asdict().items()}})
    """
)


def test_sharded_equals_unsharded(tmp_path, mc6):
    """2 CPU devices (subprocess, XLA_FLAGS): same draws, same statuses and results to f64 rounding."""
    script = tmp_path / "sharded.py"
    script.write_text(_SHARDED_SCRIPT.format(duration=DURATION, seed=SEED, n=N_DRAWS))
    out = tmp_path / "sharded.npz"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    cache = jax.config.jax_compilation_cache_dir or str(tmp_path / "cache")
    proc = subprocess.run(
        [sys.executable, str(script), str(out), cache],
        check=False,
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    sharded = np.load(out)
    for name in mc6.draws.params._fields:
        np.testing.assert_array_equal(sharded[f"p_{name}"], getattr(mc6.draws.params, name))
    for name in mc6.metrics._fields:
        ours, reference = sharded[f"m_{name}"], np.asarray(getattr(mc6.metrics, name))
        if np.issubdtype(reference.dtype, np.integer):  # status, failure step: exactly the same
            np.testing.assert_array_equal(ours, reference, err_msg=name)
        else:  # another per-device batch compiles to another program: f64 rounding only
            np.testing.assert_allclose(ours, reference, rtol=1e-12, atol=1e-15, err_msg=name)
