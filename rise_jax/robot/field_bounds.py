"""Bounds of the raw geometry fields of a model file or URDF, checked before anything is
derived from them, so that an absurd number is reported on the field that holds it; and
of the frequencies of scenario and family files."""

from __future__ import annotations

import sys

import numpy as np

MAX_LENGTH = 1e3  # m: |origin_xyz|, |com|, |tool offset| per component
MAX_AXIS = 1e6  # |axis| per component (an axis is a direction; it is normalised)
MAX_ANGLE = 4 * np.pi  # rad: |origin_rpy| per component, two turns either way
MAX_GRAVITY = 1e3  # m/s^2, about 100 g
# Sanity bounds far beyond any aerial vehicle: they keep mass-matrix arithmetic finite and
# turn a typo (1e300) into a message about the value rather than a singular matrix.
MAX_MASS = 1e6  # kg, a model file's mass or a URDF <mass>
MAX_INERTIA = 1e6  # kg m^2, each entry of an inertia
# Hz: the largest frequency_hz whose omega = 2 pi frequency_hz is still a finite float.
MAX_FREQUENCY_HZ = sys.float_info.max / (2 * np.pi)
LENGTH = {"bound": MAX_LENGTH, "what": f"entries must be at most {MAX_LENGTH:g} m in size"}
ANGLE = {"bound": MAX_ANGLE, "what": "angles must be within +-4 pi rad (two turns either way)"}
AXIS = {"bound": MAX_AXIS, "what": f"entries must be at most {MAX_AXIS:g} in size (a direction, e.g. [0, 0, 1])"}
