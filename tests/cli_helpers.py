"""Shared helpers for the CLI tests: run a ``main`` in-process, write a bad input file."""


def run_cli(main, argv, capsys):
    """(exit code, stdout, stderr) of ``main(argv)``; argparse's SystemExit becomes the code."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def write_file(tmp_path, name, text) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)
