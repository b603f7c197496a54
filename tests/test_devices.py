"""One JAX CPU device per core (rise_jax.batch.devices): the switch, and that it changes no result."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import pytest

from rise_jax.batch.devices import ENV_OVERRIDE, host_core_count, use_cpu_cores

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str, env_changes: dict, tmp_path, timeout=600):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", ENV_OVERRIDE)}
    env.update(env_changes, JAX_PLATFORMS="cpu")
    if jax.config.jax_compilation_cache_dir:  # the suite's persistent cache (conftest): reruns skip compiles
        env.update(
            JAX_COMPILATION_CACHE_DIR=jax.config.jax_compilation_cache_dir, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5"
        )
    script = tmp_path / "script.py"
    script.write_text(textwrap.dedent(code))
    return subprocess.run(
        [sys.executable, str(script)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )


def test_too_late_changes_nothing():
    """The test process's backends are up (conftest): the call must not raise or switch."""
    before = jax.device_count()
    assert use_cpu_cores(4) == 0
    assert jax.device_count() == before


def test_shard_draws_splits_over_two_devices(tmp_path):
    """Two CPU devices (subprocess): an even batch is split half and half, values intact;
    a batch the mesh cannot split, a scalar leaf, an empty tree and a one-device mesh are
    returned as they are; draw_mesh spans both devices."""
    proc = _python(
        """
        import jax
        import numpy as np
        from rise_jax.batch.devices import AXIS, draw_mesh
        from rise_jax.batch.engine import shard_draws

        devices = jax.devices()
        assert len(devices) == 2, devices
        mesh = draw_mesh()
        assert mesh.devices.size == 2 and mesh.axis_names == (AXIS,) and list(mesh.devices.flat) == devices
        tree = {"a": np.arange(8.0).reshape(4, 2), "b": np.arange(4)}
        split = shard_draws(tree)
        for name, leaf in split.items():
            shards = sorted(leaf.addressable_shards, key=lambda s: s.index[0].start)
            assert [s.device for s in shards] == devices, name
            assert [s.data.shape[0] for s in shards] == [2, 2], name
            np.testing.assert_array_equal(np.concatenate([np.asarray(s.data) for s in shards]), tree[name])
            np.testing.assert_array_equal(np.asarray(leaf), tree[name])
        for same in ({"a": np.zeros((3, 2)), "b": np.ones(3)}, {"a": np.ones(4), "s": np.float64(1.0)}):
            assert shard_draws(same) is same
        assert shard_draws({}) == {}
        one = draw_mesh(devices[:1])
        assert one.devices.size == 1 and shard_draws(tree, one) is tree
        print("ok")
        """,
        {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
        tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().endswith("ok")


@pytest.mark.parametrize(
    "env, expected",
    [
        ({}, "cores"),
        ({ENV_OVERRIDE: "3"}, 3),
        ({"XLA_FLAGS": "--xla_force_host_platform_device_count=5"}, 5),  # the user's flag wins
    ],
)
def test_device_count_in_a_fresh_process(tmp_path, env, expected):
    proc = _python(
        """
        import jax
        from rise_jax.batch.devices import use_cpu_cores
        use_cpu_cores()
        print(jax.device_count())
        """,
        env,
        tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    want = host_core_count() if expected == "cores" else expected
    assert int(proc.stdout.split()[-1]) == want


def test_bad_override_is_a_clear_error(tmp_path):
    proc = _python("from rise_jax.batch.devices import use_cpu_cores\nuse_cpu_cores()\n", {ENV_OVERRIDE: "two"}, tmp_path)
    assert proc.returncode != 0 and f"${ENV_OVERRIDE} must be a positive integer" in proc.stderr


@pytest.mark.parametrize("which", ["evaluate", pytest.param("gradient", marks=pytest.mark.slow)])
def test_sharded_tuner_batch_equals_one_device(tmp_path, which):
    """The tuner's 4 training draws split over 2 devices: same costs (and gradient) as on one."""
    proc = _python(
        f"""
        import jax
        jax.config.update("jax_enable_x64", True)
        import numpy as np
        import rise_jax
        from rise_jax.controllers.gains import default_gains
        from rise_jax.scenarios.references import paper_scenario
        from rise_jax.loop.rollout import SimSettings
        from tuning.optimize import Problem, TuneConfig, Tuner
        from tuning.parametrize import GainParametrization

        assert jax.device_count() == 2
        model, nominal = rise_jax.paper_model()
        gains = default_gains("rise")
        problem = Problem(model=model, nominal=nominal, scenario=paper_scenario(2), controller="rise",
                          initial_gains=gains, settings=SimSettings(duration=0.1, record=False))
        tuner = Tuner(problem, TuneConfig(draws=4, heldout_draws=2), GainParametrization("rise", gains))
        draws, keys, _ = tuner.training_draws(0)
        assert len(draws.params.base_mass.addressable_shards) == 2
        if "{which}" == "gradient":
            fn, first = tuner.train_fn(0), tuner.param.initial_z
        else:
            fn, first = tuner.evaluate_fn, gains
        local_draws, local_keys = jax.device_put((draws, keys), jax.devices()[0])
        sharded = fn(first, nominal, draws.params, problem.scenario, draws.disturbance, keys)
        single = fn(first, nominal, local_draws.params, problem.scenario, local_draws.disturbance, local_keys)
        # Identical statuses (and every integer), floats to 1e-12 relative: another
        # per-device batch compiles to another program, so not bit for bit.
        leaves = list(zip(jax.tree.leaves(sharded[:2]), jax.tree.leaves(single[:2])))
        assert len(leaves) > 10
        for a, b in leaves:
            a, b = np.asarray(a), np.asarray(b)
            if np.issubdtype(b.dtype, np.floating):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=0)
            else:
                np.testing.assert_array_equal(a, b)
        print("ok")
        """,
        {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
        tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().endswith("ok")
