"""Realism profiles: the vehicle's sensors, estimator and actuators, as TOML files.

A profile says what the loop's parts are (static structure, :class:`Realism`) and their
nominal numbers (traced, :class:`RealismParams`, so a Monte Carlo or the tuner can draw
them per draw like masses, :func:`sample_realism`). The shipped profiles are
``rise_jax/data/realism/{ideal,lab,harsh}.toml``; the format is in docs/model.md
("Realism profiles"):

```toml
name = "lab"
[actuator]                   # absent: the ideal [T; tau] actuator
rotors = "hex_x"             # rotor preset for a model without its own [rotors] table
time_constant_up = 0.020     # s, overrides every rotor's
time_constant_down = 0.040
joint_time_constant = 0.002  # s, first-order lag of the joint torques (0: none)
joint_speed_limit = 6.0      # rad/s, no-load speed of the joint motors (absent: none)
[sensors.position]           # one table per channel the vehicle has; absent [sensors]: perfect sensing
rate = 120.0                 # Hz (absent: every control period)
noise = 5e-4                 # standard deviation, channel units
latency = 5                  # control periods
[sensors.joint]
quantization_bits = 12       # or quantization = step (channel units)
[estimator]
kind = "kalman"              # or "identity"
position_accel_noise = 4.0   # m^2/s^3 (and joint_accel_noise, rate_cutoff)
[draws]                      # per-draw randomisation (Monte Carlo, tune)
motor_time_constant = 0.2    # relative half-width: each rotor's constants x U(1 - x, 1 + x)
noise = [0.5, 1.5]           # factor on every sensor's noise, U(lo, hi) per draw
latency = [0, 1]             # extra control periods on every channel, uniform integer per draw
```
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.files.textfiles import finite_number, read_toml
from rise_jax.loop.actuators import Actuator, ActuatorParams
from rise_jax.loop.estimators import EstimatorConfig, EstimatorParams, estimator_params
from rise_jax.loop.observer import REALISM_STREAM
from rise_jax.loop.sensors import CHANNELS, SensorConfig, SensorParams, sensor_params
from rise_jax.robot.rotors import ROTOR_PRESETS, rotor_preset

PROFILES = ("ideal", "lab", "harsh")
_TOP_KEYS = {"name", "description", "actuator", "sensors", "estimator", "draws"}
_ACTUATOR_KEYS = {"rotors", "time_constant_up", "time_constant_down", "joint_time_constant", "joint_speed_limit"}
_CHANNEL_KEYS = {"rate", "noise", "latency", "quantization", "quantization_bits"}
_ESTIMATOR_KEYS = {"kind", "position_accel_noise", "joint_accel_noise", "attitude_accel_noise", "rate_cutoff"}
_DRAW_KEYS = {"motor_time_constant", "noise", "latency"}
MAX_LATENCY = 1000  # control periods: a delay line beyond this is a typo, not a vehicle


class RealismParams(NamedTuple):
    """The traced numbers of a profile (a pytree; None where the part is absent)."""

    sensor: SensorParams | None
    estimator: EstimatorParams | None
    actuator: ActuatorParams


@dataclass(frozen=True)
class RealismSpread:
    """How :func:`sample_realism` draws a profile's numbers per draw (static)."""

    motor_time_constant: float = 0.0  # relative half-width, one factor per rotor and direction
    noise: tuple[float, float] = (1.0, 1.0)  # factor range on every noise standard deviation
    latency: tuple[int, int] = (0, 0)  # extra control periods, uniform integer (the same on every channel)

    @property
    def random(self) -> bool:
        return self.motor_time_constant > 0 or self.noise != (1.0, 1.0) or self.latency != (0, 0)


@dataclass(frozen=True, eq=False)
class Realism:
    """A realism profile (hashed by identity, like a model; resolve it once and reuse it).

    Attributes:
        name: the profile's name ("ideal", "lab", ... or the file's stem).
        sensor: the vehicle's channels and delay-line length; None: perfect sensing.
        estimator: what turns measurements into the controller's state; None with perfect sensing.
        rotors: a rotor preset's name for models without [rotors]; None: the ideal [T; tau] actuator.
        time_constants: (up, down) s overriding every rotor's, or None.
        joint_time_constant: s, 0: the joint torques follow their setpoints at once.
        joint_speed_limit: rad/s (inf: none).
        channels: {channel: {rate, noise, latency, quantization}} nominal numbers.
        estimator_values: the estimator's numbers (EstimatorParams fields).
        spread: per-draw randomisation.
    """

    name: str = "ideal"
    sensor: SensorConfig | None = None
    estimator: EstimatorConfig | None = None
    rotors: str | None = None
    time_constants: tuple[float, float] | None = None
    joint_time_constant: float = 0.0
    joint_speed_limit: float = math.inf
    channels: dict = field(default_factory=dict)
    estimator_values: dict = field(default_factory=dict)
    spread: RealismSpread = RealismSpread()
    source: str = "<built in>"

    @property
    def ideal(self) -> bool:
        return self.sensor is None and self.rotors is None and self.joint_time_constant == 0 and not math.isfinite(
            self.joint_speed_limit
        )

    def rotor_set(self, model):
        """The rotors of ``model`` under this profile: its own [rotors], else the preset; None: ideal."""
        if self.rotors is None:
            return None
        rotors = getattr(model, "rotors", None) or rotor_preset(self.rotors)
        if self.time_constants is not None:
            rotors = rotors.with_time_constants(*self.time_constants)
        return rotors

    def actuator(self, model, clip: bool = False) -> Actuator:
        return Actuator(model, self.rotor_set(model), clip=clip, joint_lag=self.joint_time_constant > 0,
                        joint_speed_limit=self.joint_speed_limit)  # fmt: skip

    def default_params(self, model, dtype=jnp.float64) -> RealismParams:
        """The profile's nominal numbers for ``model`` as arrays of ``dtype``."""
        actuator = self.actuator(model).default_params(dtype)
        actuator = actuator._replace(joint_time_constant=jnp.asarray(self.joint_time_constant, dtype))
        if self.sensor is None:
            return RealismParams(None, None, actuator)
        sensors = sensor_params(dtype, **self.channels)
        return RealismParams(sensors, estimator_params(dtype, **self.estimator_values), actuator)


IDEAL = Realism()


def sample_realism(realism: Realism, nominal: RealismParams, key) -> RealismParams:
    """One draw of the profile's numbers around ``nominal`` (pure, jittable; vmap over keys)."""
    spread = realism.spread
    if not spread.random:
        return nominal
    k_up, k_down, k_noise, k_latency = jax.random.split(key, 4)
    act = nominal.actuator
    x = spread.motor_time_constant
    factor = lambda k, like: 1.0 + jax.random.uniform(k, like.shape, like.dtype, -x, x)  # noqa: E731
    actuator = act._replace(
        rotor_time_constant_up=act.rotor_time_constant_up * factor(k_up, act.rotor_time_constant_up),
        rotor_time_constant_down=act.rotor_time_constant_down * factor(k_down, act.rotor_time_constant_down),
    )
    sensor = nominal.sensor
    if sensor is not None:
        lo, hi = spread.noise
        scale = jax.random.uniform(k_noise, (), sensor.position.noise.dtype, lo, hi)
        extra = jax.random.randint(k_latency, (), spread.latency[0], spread.latency[1] + 1, jnp.int32)
        sensor = SensorParams(*(ch._replace(noise=ch.noise * scale, latency=ch.latency + extra) for ch in sensor))
    return RealismParams(sensor, nominal.estimator, actuator)


def realism_for_key(realism: Realism, model, dtype, key) -> RealismParams | None:
    """The profile's numbers for the rollout seeded by ``key``: drawn from the key's own
    stream when the profile has [draws], else None (the nominal numbers). Monte Carlo and
    the tuner call it per draw, so draw i's vehicle depends on (seed, i) only."""
    if not realism.spread.random:
        return None
    return sample_realism(realism, realism.default_params(model, dtype), jax.random.fold_in(key, REALISM_STREAM))


def load_realism(name_or_path) -> Realism:
    """A shipped profile by name (``PROFILES``) or a profile TOML file; one ValueError on bad input."""
    text = str(name_or_path)
    if text in PROFILES:
        with resources.as_file(resources.files("rise_jax.data") / "realism" / f"{text}.toml") as path:
            return parse_realism(read_toml(path, "realism profile"), source=str(path), default_name=text)
    path = Path(text)
    if path.suffix.lower() != ".toml" and not path.exists():
        raise ValueError(f"unknown realism profile {text!r}: use one of {', '.join(PROFILES)} or a profile .toml file")
    return parse_realism(read_toml(path, "realism profile"), source=text, default_name=path.stem)


def parse_realism(doc: dict, source: str = "<realism>", default_name: str = "realism") -> Realism:
    """Validate a parsed realism profile document."""

    def fail(where, key, message):
        raise ValueError(f"{source}: {where}: field '{key}': {message}")

    _known(doc, _TOP_KEYS, lambda k: fail("top level", k, "unknown key"))
    actuator = _table(doc, "actuator", fail)
    _known(actuator, _ACTUATOR_KEYS, lambda k: fail("actuator", k, "unknown key"))
    rotors = actuator.get("rotors")
    if rotors is not None and rotors not in ROTOR_PRESETS:
        fail("actuator", "rotors", f"unknown rotor preset {rotors!r}; choose one of {', '.join(ROTOR_PRESETS)}")
    num = lambda table, where, key, default, lo=0.0: _bounded(table, where, key, default, lo, fail)  # noqa: E731
    time_constants = None
    if "time_constant_up" in actuator or "time_constant_down" in actuator:
        if rotors is None:
            fail("actuator", "time_constant_up", "rotor time constants need rotors = \"<preset>\"")
        time_constants = (num(actuator, "actuator", "time_constant_up", None), num(actuator, "actuator", "time_constant_down", None))
    joint_tau = num(actuator, "actuator", "joint_time_constant", 0.0)
    speed = num(actuator, "actuator", "joint_speed_limit", math.inf)
    if not speed > 0:
        fail("actuator", "joint_speed_limit", f"must be > 0 rad/s, got {speed}")

    sensors = _table(doc, "sensors", fail)
    channels = {}
    for name, table in sensors.items():
        where = f"sensors.{name}"
        if name not in CHANNELS:
            fail("sensors", name, f"unknown channel; the channels are {', '.join(CHANNELS)}")
        if not isinstance(table, dict):
            fail("sensors", name, f"must be a table [{where}]")
        _known(table, _CHANNEL_KEYS, lambda k, w=where: fail(w, k, "unknown key"))
        channels[name] = _channel(table, where, fail)

    estimator_table = _table(doc, "estimator", fail)
    _known(estimator_table, _ESTIMATOR_KEYS, lambda k: fail("estimator", k, "unknown key"))
    spread = _spread(_table(doc, "draws", fail), fail)
    sensor_config = estimator_config = None
    if channels:
        max_latency = max(c["latency"] for c in channels.values()) + spread.latency[1]
        sensor_config = SensorConfig(channels=tuple(c for c in CHANNELS if c in channels), max_latency=int(max_latency))
        kind = estimator_table.get("kind", "identity")
        try:
            estimator_config = EstimatorConfig(kind=kind)
        except ValueError as exc:
            fail("estimator", "kind", str(exc))
    elif estimator_table:
        fail("estimator", "kind", "an estimator needs sensors: add [sensors.<channel>] tables")
    values = {k: num(estimator_table, "estimator", k, None) for k in _ESTIMATOR_KEYS - {"kind"} if k in estimator_table}
    return Realism(
        name=str(doc.get("name", default_name)), sensor=sensor_config, estimator=estimator_config, rotors=rotors,
        time_constants=time_constants, joint_time_constant=joint_tau, joint_speed_limit=speed, channels=channels,
        estimator_values=values, spread=spread, source=source,
    )  # fmt: skip


def _channel(table, where, fail) -> dict:
    rate = _bounded(table, where, "rate", math.inf, 0.0, fail)
    if not rate > 0:
        fail(where, "rate", f"must be > 0 Hz, got {rate}")
    latency = table.get("latency", 0)
    if isinstance(latency, bool) or not isinstance(latency, int) or not 0 <= latency <= MAX_LATENCY:
        fail(where, "latency", f"must be a whole number of control periods in 0..{MAX_LATENCY}, got {latency!r}")
    if "quantization" in table and "quantization_bits" in table:
        fail(where, "quantization", "give quantization (a step) or quantization_bits, not both")
    step = _bounded(table, where, "quantization", 0.0, 0.0, fail)
    if "quantization_bits" in table:
        bits = table["quantization_bits"]
        if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 32:
            fail(where, "quantization_bits", f"must be an integer 1..32, got {bits!r}")
        step = 2 * math.pi / 2**bits  # one turn of an absolute encoder
    return {"rate": rate, "noise": _bounded(table, where, "noise", 0.0, 0.0, fail), "latency": latency,
            "quantization": step}  # fmt: skip


def _spread(table, fail) -> RealismSpread:
    _known(table, _DRAW_KEYS, lambda k: fail("draws", k, "unknown key"))
    x = _bounded(table, "draws", "motor_time_constant", 0.0, 0.0, fail)
    if not x < 1:
        fail("draws", "motor_time_constant", f"a relative half-width must be < 1, got {x}")
    noise = _pair(table, "noise", (1.0, 1.0), fail, float)
    if not 0 <= noise[0] <= noise[1]:
        fail("draws", "noise", f"need 0 <= lo <= hi, got {list(noise)}")
    latency = _pair(table, "latency", (0, 0), fail, int)
    if not 0 <= latency[0] <= latency[1] <= MAX_LATENCY:
        fail("draws", "latency", f"need 0 <= lo <= hi <= {MAX_LATENCY}, got {list(latency)}")
    return RealismSpread(x, noise, latency)


def _pair(table, key, default, fail, kind):
    if key not in table:
        return default
    value = table[key]
    ok = isinstance(value, list) and len(value) == 2 and all(
        not isinstance(v, bool) and isinstance(v, (int, float) if kind is float else int) for v in value
    )
    if not ok:
        fail("draws", key, f"must be a list [lo, hi] of {'numbers' if kind is float else 'integers'}, got {value!r}")
    return tuple(kind(finite_number(v, lambda m: fail("draws", key, m))) for v in value)


def _bounded(table, where, key, default, lo, fail):
    if key not in table:
        if default is None:
            fail(where, key, "missing")
        return default
    value = finite_number(table[key], lambda m: fail(where, key, m))
    if value < lo:
        fail(where, key, f"must be >= {lo}, got {value}")
    return value


def _table(doc, key, fail) -> dict:
    value = doc.get(key, {})
    if not isinstance(value, dict):
        fail("top level", key, f"must be a table [{key}]")
    return value


def _known(table, allowed, on_unknown):
    for key in table:
        if key not in allowed:
            on_unknown(key)


def profile_summary(realism: Realism, model) -> str:
    """One line for the console: what the loop's parts are."""
    if realism.ideal:
        return f"realism {realism.name}: perfect sensing, ideal [T; tau] actuator"
    rotors = realism.rotor_set(model)
    parts = []
    if realism.sensor is not None:
        rates = ", ".join(f"{c} {_rate(realism.channels[c]['rate'])}" for c in realism.sensor.channels)
        parts.append(f"sensors {rates}; estimator {realism.estimator.kind}")
    if rotors is not None:
        parts.append(f"{rotors.count} rotors ({rotors.name}), lag {1e3 * float(np.max(rotors.time_constant_up)):g}/"
                     f"{1e3 * float(np.max(rotors.time_constant_down)):g} ms")  # fmt: skip
    return f"realism {realism.name}: " + "; ".join(parts)


def _rate(hz: float) -> str:
    return "every period" if not math.isfinite(hz) else f"{hz:g} Hz"
