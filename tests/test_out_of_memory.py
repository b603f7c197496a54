"""XLA running out of memory ends a command with one line and exit 2, not a traceback."""

from rise_jax.cli import main as cli_main
from tests.cli_helpers import run_cli


class JaxRuntimeError(RuntimeError):
    """Stands in for jax.errors.JaxRuntimeError (matched by name, as the CLI does)."""


def test_the_message_names_the_buffer_and_what_to_lower():
    error = JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 29392519784 bytes.")
    message = cli_main._out_of_memory(error)
    assert "27.4 GiB" in message and "--stability-every" in message and "--draws" in message
    assert cli_main._out_of_memory(JaxRuntimeError("INTERNAL: something else")) == ""
    assert cli_main._out_of_memory(ValueError("RESOURCE_EXHAUSTED")) == ""


def test_a_command_that_runs_out_of_memory_exits_2_with_one_line(monkeypatch, tmp_path, capsys):
    def run(*args, **kwargs):  # the command's work, as XLA fails it
        raise JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 1073741824 bytes.")

    monkeypatch.setattr(cli_main, "_run", run)
    code, _, err = run_cli(cli_main.main, ["simulate", "--out", str(tmp_path / "run")], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "out of memory (one buffer of 1.0 GiB)" in lines[0], err

