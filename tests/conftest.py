"""Shared test setup: float64 everywhere, a persistent XLA compilation cache, model fixtures.

x64 is switched on before anything imports jax.numpy, so every test runs in float64
unless it casts explicitly (the float32 tests do).
"""

import jax

jax.config.update("jax_enable_x64", True)
# Initialise the backends now, with JAX's default single CPU device, so a test that calls
# a CLI's main() in-process (which asks for one device per core, rise_jax.batch.devices) cannot
# change the device count for the tests after it. The sharded path is tested in a
# subprocess with two devices (test_montecarlo).
jax.devices()

import os  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import rise_jax  # noqa: E402

DATA = Path(__file__).parent / "data"


def pytest_configure(config):
    """Persistent compilation cache: reruns skip most of the XLA compile time."""
    cache = getattr(config, "cache", None)
    if cache is not None:
        path = Path(cache.mkdir("jax_compilation_cache"))
    else:  # cacheprovider disabled (-p no:cacheprovider)
        path = Path(tempfile.gettempdir()) / f"rise_jax_test_jax_cache_{os.getuid()}"
        path.mkdir(exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # The CLI's own cache setting (rise_jax.cli.cache) points at the same folder, so a
    # command run in-process or in a subprocess shares the suite's compiled programs.
    os.environ["RISE_JAX_CACHE_DIR"] = str(path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@pytest.fixture(scope="session")
def paper():
    """(model, params) of the seed paper's arm, Table I."""
    return rise_jax.paper_model()


@pytest.fixture(scope="session")
def arm3():
    """(model, params) of tests/data/arm3_mixed.toml: 4 joints, mixed axes, full inertias."""
    return rise_jax.load_model(DATA / "arm3_mixed.toml")


@pytest.fixture(scope="session")
def no_arm():
    """(model, params) of tests/data/no_arm.toml: a pure multirotor (0 joints)."""
    return rise_jax.load_model(DATA / "no_arm.toml")


def random_samples(model, params, rng, count):
    """``count`` random (q, qd, u, delta) as numpy float64 arrays, stacked on axis 0.

    Roll and pitch stay in (-1.3, 1.3) (away from the Euler singularity), thrust is
    around hover, torques and disturbances are of a size the system sees in flight.
    """
    n = model.n_joints
    weight = float(params.total_mass) * model.gravity
    q = np.concatenate(
        [
            rng.uniform(-2.0, 2.0, (count, 3)),
            rng.uniform(-1.3, 1.3, (count, 2)),
            rng.uniform(-np.pi, np.pi, (count, 1)),
            rng.uniform(-np.pi, np.pi, (count, n)),
        ],
        axis=1,
    )
    qd = np.concatenate(
        [rng.normal(0.0, 1.0, (count, 3)), rng.normal(0.0, 1.0, (count, 3)), rng.normal(0.0, 2.0, (count, n))],
        axis=1,
    )
    u = np.concatenate(
        [
            weight * rng.uniform(0.3, 1.7, (count, 1)),
            rng.normal(0.0, 0.3, (count, 3)),
            rng.normal(0.0, 0.2, (count, n)),
        ],
        axis=1,
    )
    delta = np.concatenate(
        [rng.normal(0.0, 2.0, (count, 3)), rng.normal(0.0, 0.1, (count, 3)), rng.normal(0.0, 0.05, (count, n))],
        axis=1,
    )
    return q, qd, u, delta


@pytest.fixture(scope="session")
def sample_states():
    """The sampler above, as a fixture (tests/ is not a package)."""
    return random_samples
