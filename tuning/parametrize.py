"""Gains <-> an unconstrained vector the optimisers move.

Every free diagonal entry g of a controller's gains becomes one real z:

    no upper bound:   g = lower + exp(z)                       (positivity by construction)
    upper bound:      g = exp(log lower + (log upper - log lower) sigmoid(z))

Log scale because the gains span five decades (Lambda_f3 = 0.01 ... K_fp = 3200): an Adam
step then changes every gain by a similar *relative* amount. Frozen entries keep their
initial value. With ``enforce_theorem2`` the RISE entries Lambda_u2 / Lambda_f2 get the
lower bound 0.5 (1 + margin), so 2 Lambda_2 > I holds at every iterate (Theorem 2); an
initial point below it (Table I's joint channels) is projected and the projection reported.
A lower bound may be an array of the gain's shape (one floor per channel): that is how
``--enforce-lemma2`` puts Lemma 2's per-channel floor on Lambda_3 (tuning/lemma2.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.controllers import CONTROLLERS, gain_spec
from rise_jax.controllers.gains import THEOREM2_MARGIN, theorem2_floor

DEFAULT_LOWER = 1e-6


@dataclass(frozen=True, eq=False)
class Bounds:
    """``lower``: a number or an array of the gain's shape (per-channel floors); ``upper``: a number or None."""

    lower: float | np.ndarray = DEFAULT_LOWER
    upper: float | None = None


class GainParametrization:
    """Maps gains dicts to flat unconstrained vectors and back (see module docstring)."""

    def __init__(
        self,
        controller: str,
        initial: dict,
        frozen: tuple[str, ...] = (),
        bounds: dict[str, Bounds] | None = None,
        enforce_theorem2: bool = False,
        theorem2_margin: float = THEOREM2_MARGIN,
    ):
        if controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {controller!r}")
        spec = gain_spec(controller)
        unknown = [name for name in list(frozen) + list(bounds or {}) if name not in spec.names]
        if unknown:
            raise ValueError(f"unknown gain names for {controller}: {', '.join(unknown)}")
        # The log scale below makes every free entry positive: a gain that may be zero or
        # negative needs another map.
        signed = [name for name in spec.names if name not in frozen and not spec.gain(name).positive]
        if signed:
            raise ValueError(f"{controller} gains {', '.join(signed)} may be zero or negative: freeze them")
        self.controller = controller
        self.names = [name for name in spec.names if name not in frozen]
        self.frozen = {name: jnp.asarray(initial[name]) for name in frozen}
        self.shapes = {name: np.shape(initial[name]) for name in self.names}
        bounds = dict(bounds or {})
        if enforce_theorem2:
            for name in spec.theorem2_gains:
                old = bounds.get(name, Bounds())
                bounds[name] = Bounds(np.maximum(old.lower, theorem2_floor(theorem2_margin)), old.upper)
        self.bounds = {name: bounds.get(name, Bounds()) for name in self.names}
        self._lower = {}  # name -> flat float64 array of the gain's size
        for name, b in self.bounds.items():
            size = int(np.prod(self.shapes[name])) if self.shapes[name] else 1
            lower = np.asarray(b.lower, dtype=np.float64)
            if lower.ndim and lower.shape != self.shapes[name]:
                raise ValueError(f"lower bound of {name} has shape {lower.shape}, the gain has {self.shapes[name]}")
            self._lower[name] = np.broadcast_to(lower.ravel() if lower.ndim else lower, (size,)).copy()
            finite = np.all(np.isfinite(self._lower[name])) and (b.upper is None or np.isfinite(b.upper))
            ordered = np.all(self._lower[name] > 0) and (b.upper is None or np.all(b.upper > self._lower[name]))
            if not (finite and ordered):
                raise ValueError(
                    f"bounds of {name} must be finite with 0 < lower < upper, got lower {b.lower}, upper {b.upper}"
                )
        self.projected: list[str] = []  # gains the initial point had to be moved for
        self.projected_entries: dict[str, list[int]] = {}  # ... and which of their entries
        self.initial_z = self.to_z(initial, record=True)

    def lower(self, name: str) -> np.ndarray:
        """The lower bound of ``name`` per entry (flat)."""
        return self._lower[name]

    @property
    def size(self) -> int:
        return int(sum(int(np.prod(s)) if s else 1 for s in self.shapes.values()))

    def to_z(self, gains: dict, record: bool = False) -> jnp.ndarray:
        """Unconstrained vector of ``gains`` (entries outside their bounds are projected in;
        with ``record`` the projected gains and entries are noted in ``projected*``)."""
        parts = []
        for name in self.names:
            b = self.bounds[name]
            g = np.asarray(gains[name], dtype=np.float64).ravel()
            lo, hi = self._lower[name], b.upper
            inside_lo = lo * (1 + 1e-3) + 1e-12
            outside = (g < inside_lo) | ((g > hi * (1 - 1e-3)) if hi is not None else False)
            if record and np.any(outside):
                self.projected.append(name)
                self.projected_entries[name] = [int(i) for i in np.flatnonzero(outside)]
            if hi is None:
                g = np.maximum(g, inside_lo)
                parts.append(np.log(g - lo))
            else:
                g = np.clip(g, inside_lo, hi * (1 - 1e-3))
                frac = (np.log(g) - np.log(lo)) / (np.log(hi) - np.log(lo))
                parts.append(np.log(frac) - np.log1p(-frac))
        return jnp.asarray(np.concatenate(parts) if parts else np.zeros(0))

    def to_gains(self, z) -> dict:
        """Gains dict (jnp, differentiable in z) of an unconstrained vector."""
        gains = dict(self.frozen)
        offset = 0
        for name in self.names:
            shape = self.shapes[name]
            size = int(np.prod(shape)) if shape else 1
            piece = z[offset : offset + size]
            offset += size
            b = self.bounds[name]
            # The bounds are float64 numpy arrays: cast them, or a float32 z would give
            # float64 gains (with x64 on) and promote a float32 rollout.
            lower = jnp.asarray(self._lower[name], piece.dtype)
            if b.upper is None:
                g = lower + jnp.exp(piece)
            else:
                a, c = jnp.log(lower), jnp.log(jnp.asarray(b.upper, piece.dtype))
                g = jnp.exp(a + (c - a) * jax.nn.sigmoid(piece))
            gains[name] = g.reshape(shape)
        return gains


def parse_bounds(items: list[str]) -> dict[str, Bounds]:
    """``["K_up=0.1:100", "Lambda_f3=0.001:"]`` -> bounds (CLI syntax NAME=LOWER:UPPER)."""
    bounds = {}
    for item in items:
        name, sep, rng = item.partition("=")
        lo, colon, hi = rng.partition(":")
        if not sep or not colon:
            raise ValueError(f"bound {item!r} must look like NAME=LOWER:UPPER (either side may be empty)")
        try:
            lower = float(lo) if lo else DEFAULT_LOWER
            upper = float(hi) if hi else None
        except ValueError:
            raise ValueError(f"bound {item!r}: LOWER and UPPER must be numbers") from None
        bounds[name.strip()] = Bounds(lower, upper)
    return bounds
