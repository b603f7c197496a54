"""Scenario families with [end_effector]: tool paths with ranges, joints by inverse kinematics
per draw, paths the arm cannot follow rejected and counted, draws that depend only on their
index, and bad family files that name the field."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.scenarios.inverse_kinematics import hover_tool_position
from rise_jax.scenarios.references import Reference
from rise_jax.scenarios.scenario_family import (
    MAX_CANDIDATES,
    load_family,
    parse_family,
    sample_family,
    sample_scenarios,
)
from rise_jax.scenarios.tool_family import CircleRanges, WaypointRanges

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "hexarotor_arm"
THETA0 = [0.0, -0.9, -0.6]
# Three waypoints in 1 s: the tool from its home point to a sampled pick point and back up.
PICK = {
    "duration": 1.0,
    "end_effector": {
        "theta0": THETA0,
        "interpolation": "stop",
        "points": {"home": [0.20, 0.0, -0.30], "pick": [[0.16, 0.21], [-0.13, -0.07], [-0.40, -0.36]]},
        "waypoints": {"t": [0.0, 0.5, 1.0], "at": ["home", "pick", "pick"], "above": [0.0, 0.05, 0.0]},
    },
    "disturbance": {"z": {"offset": [0.5, 1.5]}},
}


@pytest.fixture(scope="module")
def hexarotor():
    return rise_jax.load_model(str(EXAMPLE / "robot.urdf"))


def _family(doc):
    return parse_family(doc, 3, source="test family")


def _tool_on_reference(model, nominal, reference, times):
    """Hover-pose tool of a 7-channel reference at times, (T, 3)."""
    ref = jax.vmap(reference)(jnp.asarray(times))
    return np.asarray(jax.vmap(lambda r: hover_tool_position(model, nominal, r[4:], r[:3], r[3]))(ref))


def test_named_points_are_shared_by_their_waypoints(hexarotor):
    """Every waypoint at "pick" is at the same sampled point; the joints from IK put the hover
    pose's tool on the sampled path at the waypoints (1e-9 m) for every draw; draw i is the
    same in any batch."""
    model, nominal = hexarotor
    family = _family(PICK)
    assert isinstance(family.end_effector.path, WaypointRanges)
    batch, rejected = sample_family(family, jax.random.key(0), np.arange(6), model, nominal)
    assert isinstance(batch.reference, Reference)
    assert rejected.candidates == 6 + rejected.total
    picks = []
    for i in range(6):
        reference = jax.tree.map(lambda x, i=i: x[i], batch.reference)
        tool = _tool_on_reference(model, nominal, reference, [0.0, 0.5, 1.0])
        np.testing.assert_allclose(tool[0], [0.20, 0.0, -0.30], atol=1e-9)
        np.testing.assert_allclose(tool[1] - tool[2], [0.0, 0.0, 0.05], atol=1e-9)  # above the same point
        assert 0.16 - 1e-9 <= tool[2][0] <= 0.21 + 1e-9 and -0.13 - 1e-9 <= tool[2][1] <= -0.07 + 1e-9
        assert -0.40 - 1e-9 <= tool[2][2] <= -0.36 + 1e-9
        picks.append(tool[2])
    assert len({tuple(np.round(p, 9)) for p in picks}) == 6  # every draw its own pick point
    again, _ = sample_family(family, jax.random.key(0), [4, 1], model, nominal)
    for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(batch)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[[4, 1]])
    # The rest of the draw (here the disturbance) is the plain family's draw.
    with pytest.raises(ValueError, match="sample_family"):
        sample_scenarios(family, jax.random.key(0), [0])


def test_stop_interpolation_keeps_the_tool_path_in_its_waypoint_boxes(hexarotor):
    """Between two waypoints the sampled "stop" path stays within their box on every axis."""
    model, nominal = hexarotor
    batch, _ = sample_family(_family(PICK), jax.random.key(3), np.arange(2), model, nominal)
    times = np.linspace(0.0, 1.0, 201)
    for i in range(2):
        reference = jax.tree.map(lambda x, i=i: x[i], batch.reference)
        tool = _tool_on_reference(model, nominal, reference, times)
        ends = _tool_on_reference(model, nominal, reference, [0.0, 0.5, 1.0])
        for k in range(2):
            inside = tool[(times >= 0.5 * k) & (times <= 0.5 * (k + 1))]
            low, high = np.minimum(ends[k], ends[k + 1]), np.maximum(ends[k], ends[k + 1])
            # the IK grid's Hermite joints follow the path to well below a micrometre
            assert np.all(inside >= low - 1e-7) and np.all(inside <= high + 1e-7)


def test_unreachable_samples_are_rejected_and_counted(hexarotor):
    """Pick points partly beyond the arm's reach: the out-of-reach candidates are counted and
    drawn again, and every accepted draw is followed to the IK tolerance; a family that is
    never reachable is a ValueError that says so."""
    model, nominal = hexarotor
    doc = {**PICK, "end_effector": {**PICK["end_effector"],
           "points": {"home": [0.20, 0.0, -0.30], "pick": [[0.16, 0.21], [-0.13, -0.07], [-0.60, -0.36]]}}}  # fmt: skip
    batch, rejected = sample_family(_family(doc), jax.random.key(1), np.arange(12), model, nominal)
    assert rejected.out_of_reach > 0 and rejected.candidates == 12 + rejected.total
    assert "out of reach" in rejected.describe()
    for i in range(12):
        reference = jax.tree.map(lambda x, i=i: x[i], batch.reference)
        tool = _tool_on_reference(model, nominal, reference, [0.5, 1.0])
        assert tool[1][2] >= -0.60 - 1e-9 and np.isfinite(tool).all()
    never = {**PICK, "end_effector": {**PICK["end_effector"],
             "points": {"home": [0.20, 0.0, -0.30], "pick": [[1.0, 1.2], 0.0, -0.4]}}}  # fmt: skip
    with pytest.raises(ValueError, match=f"no tool path the arm can follow in {MAX_CANDIDATES} candidates"):
        sample_family(_family(never), jax.random.key(1), np.arange(2), model, nominal)


def test_a_circle_family(hexarotor):
    """[end_effector.circle]: a horizontal circle of sampled centre and radius, one turn a second."""
    model, nominal = hexarotor
    doc = {
        "duration": 1.0,
        "end_effector": {"theta0": THETA0, "circle": {
            "centre": [[0.17, 0.19], 0.0, [-0.36, -0.32]], "radius": [0.01, 0.03], "frequency_hz": 1.0}},
    }  # fmt: skip
    family = _family(doc)
    assert isinstance(family.end_effector.path, CircleRanges)
    batch, rejected = sample_family(family, jax.random.key(2), np.arange(3), model, nominal)
    assert rejected.total == 0
    times = np.linspace(0.0, 1.0, 21)[:-1]  # one turn, evenly: the mean is the centre
    radii = []
    for i in range(3):
        reference = jax.tree.map(lambda x, i=i: x[i], batch.reference)
        tool = _tool_on_reference(model, nominal, reference, times)
        centre = tool.mean(axis=0)
        radius = np.linalg.norm(tool - centre, axis=1)
        assert np.ptp(tool[:, 2]) < 1e-9 and np.ptp(radius) < 1e-9  # horizontal, round
        assert 0.01 - 1e-9 <= radius[0] <= 0.03 + 1e-9
        assert 0.17 - 1e-9 <= centre[0] <= 0.19 + 1e-9 and abs(centre[1]) < 1e-9 and -0.36 <= centre[2] <= -0.32
        radii.append(radius[0])
    assert np.ptp(radii) > 1e-4


def test_the_example_family_loads():
    family = load_family(EXAMPLE / "pick_and_place_family.toml", 3)
    assert family.duration == 10.0 and family.end_effector.path.interpolation == "stop"


@pytest.mark.parametrize(
    "end_effector, needle",
    [
        ({"waypoints": {"t": [0, 1], "at": ["home", "nowhere"]}, "points": {"home": [0, 0, -0.3]}},
         "entry 2 names point 'nowhere'"),
        ({"waypoints": {"t": [0, 1], "at": ["a", "a"]}}, "field 'points'"),
        ({"waypoints": {"t": [0, 1], "x": [0, 0], "y": [0, 0]}}, "field 'z': missing"),
        ({"waypoints": {"t": [0, 1], "x": [0, 0, 0], "y": [0, 0], "z": [0, 0]}}, "field 'x': must be a list of 2"),
        ({"waypoints": {"t": [1, 0], "x": [0, 0], "y": [0, 0], "z": [0, 0]}}, "increase strictly"),
        ({"waypoints": {"t": [0, 1], "x": [[0.2, 0.1], 0], "y": [0, 0], "z": [0, 0]}}, "low > high"),
        ({"waypoints": {"t": [0, 1], "x": [0, 0], "y": [0, 0], "z": [0, 0]}, "interpolation": "cubic"},
         "field 'interpolation'"),
        ({"waypoints": {"t": [0, 1], "x": [0, 0], "y": [0, 0], "z": [0, 0]},
          "circle": {"centre": [0, 0, 0], "radius": 0.1, "omega": 1}}, "exactly one of"),
        ({"circle": {"centre": [0, 0], "radius": 0.1, "omega": 1}}, "field 'centre'"),
        ({"circle": {"centre": [0, 0, 0], "radius": -0.1, "omega": 1}}, "field 'radius'"),
        ({"circle": {"centre": [0, 0, 0], "radius": 0.1, "omega": 1, "normal": "w"}}, "field 'normal'"),
        ({"waypoints": {"t": [0, 1], "x": [0, 0], "y": [0, 0], "z": [0, 0]}, "theta0": [0.0]}, "field 'theta0'"),
        ({"waypoints": {"t": [0, 1], "x": [0, 0], "y": [0, 0], "z": [0, 0]}, "speed": 1}, "field 'speed': unknown"),
    ],
)  # fmt: skip
def test_bad_end_effector_families_name_the_field(end_effector, needle):
    with pytest.raises(ValueError, match=None) as info:
        _family({"end_effector": end_effector, "duration": 1.0})
    assert needle in str(info.value) and "test family" in str(info.value)


def test_joints_and_a_circle_without_duration_are_refused():
    circle = {"circle": {"centre": [0, 0, 0], "radius": 0.1, "omega": 1}}
    with pytest.raises(ValueError, match="the joints come from"):
        _family({"duration": 1.0, "end_effector": circle, "reference": {"joint1": {"offset": 0.1}}})
    with pytest.raises(ValueError, match="needs a duration"):
        _family({"end_effector": circle})
