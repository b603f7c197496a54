"""What a repeated command skips: the traced programs kept beside the compilation cache
(rise_jax.files.programs), scipy's import (the command filter's matrix exponential), and
as the ``rise-jax`` program most of the garbage collector's work and the interpreter's
teardown (rise_jax.cli.main)."""

import gc
import json
import os
import subprocess
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from cli_helpers import run_cli

import rise_jax.cli.main as cli_main
import rise_jax.cli.simulate as simulate_cli
from rise_jax.cli.main import main
from rise_jax.controllers.cascade import ControlSettings, command_filter_matrices, small_expm
from rise_jax.files import programs


@pytest.mark.parametrize("wn, zeta, dt", [(20.0, 1.0, 1e-3), (20.0, 0.7, 5e-3), (3.0, 2.5, 0.02), (200.0, 0.3, 0.05)])
def test_the_command_filter_is_scipys_exact_discretisation(wn, zeta, dt):
    settings = ControlSettings(filter_wn=wn, filter_zeta=zeta, dt=dt)
    a = np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]])
    aug = np.zeros((3, 3))
    aug[:2, :2], aug[:2, 2] = a * dt, np.array([0.0, wn**2]) * dt
    phi = scipy.linalg.expm(aug)
    got_a, got_b = command_filter_matrices(settings)
    # Both are approximations: they agree to rounding times the squarings (8 at wn dt = 10)
    np.testing.assert_allclose(got_a, phi[:2, :2], rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(got_b, phi[:2, 2], rtol=1e-11, atol=1e-14)


def test_small_expm_equals_scipys_on_general_matrices():
    rng = np.random.default_rng(0)
    for scale in (1e-3, 0.3, 2.0, 40.0):
        a = scale * rng.standard_normal((4, 4))
        np.testing.assert_allclose(small_expm(a), scipy.linalg.expm(a), rtol=1e-10, atol=1e-12 * np.exp(4 * scale))
    np.testing.assert_array_equal(small_expm(np.zeros((3, 3))), np.eye(3))


class _Arm(NamedTuple):
    lengths: np.ndarray
    name: str


def _program(arm: _Arm, gain: float):
    def run(x, k):
        return jnp.sum(jnp.sin(x * arm.lengths[:, None]) * k, axis=0) * gain, {"peak": jnp.max(x)}

    return jax.jit(run)


ARGS = (np.linspace(0.0, 1.0, 5), np.float64(2.0))


def test_a_kept_program_gives_the_traced_programs_results_without_tracing(tmp_path, monkeypatch):
    arm = _Arm(np.array([0.3, 0.2]), "two links")
    direct = _program(arm, 1.5)(*ARGS)
    first = programs.compile_program(_program(arm, 1.5), ARGS, (arm, 1.5), folder=tmp_path)(*ARGS)
    kept = list(tmp_path.glob("*.jaxexport"))
    assert len(kept) == 1
    monkeypatch.setattr(programs.export, "export", _no_tracing)
    again = programs.compile_program(_program(arm, 1.5), ARGS, (arm, 1.5), folder=tmp_path)(*ARGS)
    for result in (first, again):
        for x, y in zip(jax.tree.leaves(result), jax.tree.leaves(direct)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert list(tmp_path.glob("*.jaxexport")) == kept


def _no_tracing(*_args, **_kwargs):
    raise AssertionError("traced, but the program was kept")


def test_the_key_changes_with_everything_tracing_reads():
    arm = _Arm(np.array([0.3, 0.2]), "two links")
    base = programs.program_key((arm, 1.5), ARGS)
    assert programs.program_key((_Arm(np.array([0.3, 0.2]), "two links"), 1.5), ARGS) == base
    changed = [
        ((_Arm(np.array([0.3, 0.2000001]), "two links"), 1.5), ARGS),  # an array's value
        ((_Arm(np.array([0.3, 0.2], dtype=np.float32), "two links"), 1.5), ARGS),  # its dtype
        ((arm._replace(name="other"), 1.5), ARGS),
        ((arm, 1.6), ARGS),
        ((arm, 1.5), (np.linspace(0.0, 1.0, 6), np.float64(2.0))),  # an argument's shape
        ((arm, 1.5), (np.linspace(0.0, 1.0, 5), 2.0)),  # a weakly typed argument
        ((arm, 1.5), (np.linspace(0.0, 1.0, 5).astype(np.float32), np.float64(2.0))),
    ]
    keys = {programs.program_key(closure, args) for closure, args in changed}
    assert base not in keys and len(keys) == len(changed)


def test_what_cannot_be_keyed_or_read_is_traced_again(tmp_path):
    arm = _Arm(np.array([0.3, 0.2]), "two links")
    with pytest.raises(programs.Unkeyable):
        programs.program_key((arm, lambda t: t), ARGS)
    compiled = programs.compile_program(_program(arm, 1.5), ARGS, (arm, lambda t: t), folder=tmp_path)
    np.testing.assert_array_equal(np.asarray(compiled(*ARGS)[0]), np.asarray(_program(arm, 1.5)(*ARGS)[0]))
    assert not list(tmp_path.glob("*"))  # nothing kept for a closure without a key
    programs.compile_program(_program(arm, 1.5), ARGS, (arm, 1.5), folder=tmp_path)
    (file,) = tmp_path.glob("*.jaxexport")
    data = bytearray(file.read_bytes())
    data[-10] ^= 0xFF
    file.write_bytes(bytes(data))
    again = programs.compile_program(_program(arm, 1.5), ARGS, (arm, 1.5), folder=tmp_path)
    np.testing.assert_array_equal(np.asarray(again(*ARGS)[0]), np.asarray(_program(arm, 1.5)(*ARGS)[0]))
    assert file.read_bytes() != bytes(data)  # the damaged file was replaced by a good one


def test_a_repeated_simulate_does_not_trace_its_rollout(tmp_path, capsys, monkeypatch):
    traced = []
    make = simulate_cli.make_rollout

    def counting(*args, **kwargs):
        step = make(*args, **kwargs)

        def run(*a):
            traced.append(1)
            return step(*a)

        return run

    monkeypatch.setattr(simulate_cli, "make_rollout", counting)
    argv = ["simulate", "--duration", "0.3", "--controller", "asmc", "--out", str(tmp_path / "s")]
    assert run_cli(main, argv, capsys)[0] == 0
    first = dict(np.load(tmp_path / "s" / "trajectory.npz"))
    traced.clear()
    assert run_cli(main, [*argv, "--force"], capsys)[0] == 0
    assert not traced
    again = dict(np.load(tmp_path / "s" / "trajectory.npz"))
    assert first.keys() == again.keys() and all(np.array_equal(first[k], again[k]) for k in first)
    assert json.loads((tmp_path / "s" / "metrics.json").read_text())["status"] == "ok"


def test_cache_info_counts_and_clear_deletes_the_kept_programs(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("RISE_JAX_CACHE_DIR", str(tmp_path))
    arm = _Arm(np.array([0.3, 0.2]), "two links")
    programs.compile_program(_program(arm, 1.5), ARGS, (arm, 1.5), folder=tmp_path / programs.FOLDER)
    code, out, _ = run_cli(main, ["cache", "info"], capsys)
    assert code == 0 and "traced programs: 1" in out
    code, out, _ = run_cli(main, ["cache", "clear"], capsys)
    assert code == 0 and "and 1 traced program," in out
    assert not list((tmp_path / programs.FOLDER).glob("*"))


def test_main_called_in_process_leaves_the_garbage_collector_alone(tmp_path, capsys):
    before, frozen = gc.get_threshold(), gc.get_freeze_count()
    assert main(["cache", "info"]) == 0
    assert gc.get_threshold() == before and gc.get_freeze_count() == frozen
    assert "entries" in capsys.readouterr().out


def test_the_program_runs_the_exit_handlers_and_ends_without_teardown(tmp_path):
    """As the rise-jax program: the exit code is the command's, its output and the exit
    handlers' come out in order, and a module's teardown hook never runs."""
    script = (
        "import atexit, sys\n"
        "class Teardown:\n"
        "    def __del__(self): print('teardown', flush=True)\n"
        "keep = Teardown()  # a module global: only the interpreter's teardown deletes it\n"
        "atexit.register(lambda: print('exit handler', flush=True))\n"
        "from rise_jax.cli.main import main\n"
        "sys.argv = ['rise-jax', *sys.argv[1:]]\n"
        "print('returned', main())\n"
    )
    env = dict(os.environ, RISE_JAX_CACHE_DIR=str(tmp_path / "cache"))
    run = lambda *words: subprocess.run([sys.executable, "-c", script, *words], capture_output=True, text=True,
                                        env=env, timeout=120, check=False)  # fmt: skip
    ok = run("cache", "info")
    assert ok.returncode == 0, ok.stderr
    lines = ok.stdout.splitlines()
    assert lines[-1] == "exit handler" and "teardown" not in lines and "returned 0" not in lines, lines
    assert any(line.startswith("entries") for line in lines)
    bad = run("simulate", "--scenario", "9", "--out", str(tmp_path / "run"))
    assert bad.returncode == 2 and bad.stdout.splitlines()[-1] == "exit handler", (bad.returncode, bad.stdout)
    assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr


@pytest.mark.parametrize(
    "words, several",
    [(["montecarlo", "--draws", "2", "--out", "d"], False),
     (["montecarlo", "--draws", "2", "--num-processes", "1", "--out", "d"], False),
     (["montecarlo", "--draws", "2", "--num-processes", "2", "--process-id", "1", "--coordinator", "h:1", "--out", "d"],
      True),
     (["tune", "--cluster", "--out", "d"], True), (["simulate", "--out", "d"], False)],
)  # fmt: skip
def test_a_multi_process_run_keeps_the_normal_exit(words, several):
    """Its distributed runtime shuts down with the interpreter, so only one-process runs skip the teardown."""
    parser, _ = cli_main._parser_for(words)
    assert cli_main._asked_for_processes(parser.parse_args(words)) is several
