"""experiments/line_under_profile.py ``--at``: the gains at a point of the log-gain line
between two files, with the tuned file's command filter (no rollout is flown)."""

from pathlib import Path

import numpy as np
import pytest

import rise_jax
from experiments import line_under_profile
from rise_jax.controllers.gains import load_gains, load_gains_control
from tuning.parametrize import DEFAULT_LOWER

START = str(Path(__file__).parents[1] / "experiments" / "outputs" / "lab_start" / "rise_lab_start.json")
TUNED = str(Path(rise_jax.__file__).parent / "data" / "gains" / "rise_lab_tuned.json")


def _point(tmp_path, a):
    out = tmp_path / f"a{a}"
    assert line_under_profile.main(["--start", START, "--tuned", TUNED, "--at", str(a), "--out", str(out)]) == 0
    return load_gains(out / "gains.json", 2, "rise", warn=False)[1], load_gains_control(out / "gains.json")


def test_the_ends_of_the_line_are_the_files_and_the_middle_is_their_geometric_mean(tmp_path):
    start = load_gains(START, 2, "rise", warn=False)[1]
    tuned = load_gains(TUNED, 2, "rise", warn=False)[1]
    at0, control = _point(tmp_path, 0.0)
    at1, _ = _point(tmp_path, 1.0)
    half, _ = _point(tmp_path, 0.5)
    assert control == load_gains_control(TUNED)
    moved = 0
    for name in start:
        np.testing.assert_allclose(at0[name], start[name], rtol=1e-12, err_msg=name)
        np.testing.assert_allclose(at1[name], tuned[name], rtol=1e-12, err_msg=name)
        # Every entry is lower + exp(z) above the parametrization's default floor, so the
        # line's midpoint is the geometric mean of the entries' heights above it.
        lo = DEFAULT_LOWER
        mean = lo + np.sqrt((np.asarray(start[name]) - lo) * (np.asarray(tuned[name]) - lo))
        np.testing.assert_allclose(half[name], mean, rtol=1e-12, err_msg=name)
        moved += int(not np.allclose(start[name], tuned[name]))
    assert moved > 5


def test_realism_is_required_without_at(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        line_under_profile.main(["--start", START, "--tuned", TUNED, "--out", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "--realism is required unless --at is given" in capsys.readouterr().err
    assert not (tmp_path / "validation.json").exists()
