"""A controller's gains, declared once by its module: names, shapes and what the library checks.

Every matrix gain is diagonal, one entry per channel of its group: the underactuated
channels u = (x, y), the fully actuated channels f = (z, roll, pitch, yaw, joint1..n), or
one scalar shared by a subsystem's channels. Gains files, their validation, the rollout's
input check, the tuner's parametrisation and the control law itself all read the spec, so
a gain's name is written in one place only.
"""

from __future__ import annotations

from dataclasses import dataclass

SUBSYSTEMS = ("u", "f")


def channel_names(n_joints: int) -> dict[str, list[str]]:
    """The channels of each group, in the order of a gain's entries."""
    return {
        "u": ["x", "y"],
        "f": ["z", "roll", "pitch", "yaw"] + [f"joint{i + 1}" for i in range(n_joints)],
    }


@dataclass(frozen=True)
class Gain:
    name: str  # as written in gains files, e.g. "K_up"
    subsystem: str  # "u" or "f": the subsystem whose law reads it
    role: str  # the law's name for it, the same in both subsystems, e.g. "kp"
    scalar: bool = False  # one number for all the subsystem's channels instead of one per channel
    positive: bool = True
    # Entries are forces or torques per unit of error, so they scale with the channel's
    # inertia (gains_for_model); bandwidths and filter constants (1/s, 1/s^2, s) do not.
    input_level: bool = False
    theorem2: bool = False  # Theorem 2 (section IV-B) needs every entry above 1/2 (2 Lambda_2 > I)
    doc: str = ""

    @property
    def group(self) -> str:
        """One of "u" (2 entries), "f" (4 + n entries) or "scalar"."""
        return "scalar" if self.scalar else self.subsystem


@dataclass(frozen=True)
class GainSpec:
    controller: str
    default_file: str  # the shipped gains, in rise_jax/data/gains, for the paper's 2-joint arm
    gains: tuple[Gain, ...]  # in the order gains files list them

    def __post_init__(self):
        names = [g.name for g in self.gains]
        roles = [(g.subsystem, g.role) for g in self.gains]
        if len(set(names)) != len(names) or len(set(roles)) != len(roles):
            raise ValueError(f"{self.controller}: gain names and (subsystem, role) pairs must be unique")
        for g in self.gains:
            if g.subsystem not in SUBSYSTEMS:
                raise ValueError(f"{self.controller}: gain {g.name} has subsystem {g.subsystem!r}, not u or f")
            # A scalar has no channels to scale or to check per channel.
            if g.scalar and (g.input_level or g.theorem2):
                raise ValueError(f"{self.controller}: scalar gain {g.name} cannot be input-level or a Theorem 2 gain")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.gains)

    @property
    def groups(self) -> dict[str, str]:
        """Gain name -> "u", "f" or "scalar"."""
        return {g.name: g.group for g in self.gains}

    def gain(self, name: str) -> Gain:
        for g in self.gains:
            if g.name == name:
                return g
        raise KeyError(f"{self.controller} has no gain {name!r}")

    def shape(self, name: str, n_joints: int) -> tuple[int, ...]:
        """The gain's array shape for an arm with ``n_joints``: (), (2,) or (4 + n,)."""
        g = self.gain(name)
        return () if g.scalar else (len(channel_names(n_joints)[g.subsystem]),)

    def law_names(self, subsystem: str) -> dict[str, str]:
        """Role -> gain name for one subsystem's law, e.g. {"kp": "K_up", ...}."""
        return {g.role: g.name for g in self.gains if g.subsystem == subsystem}

    @property
    def input_level_gains(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.gains if g.input_level)

    @property
    def theorem2_gains(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.gains if g.theorem2)
