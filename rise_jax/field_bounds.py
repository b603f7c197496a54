"""Bounds of the raw geometry fields of a model file or URDF, checked before anything is
derived from them, so that an absurd number is reported on the field that holds it."""

from __future__ import annotations

import numpy as np

MAX_LENGTH = 1e3  # m: |origin_xyz|, |com|, |tool offset| per component
MAX_AXIS = 1e6  # |axis| per component (an axis is a direction; it is normalised)
MAX_ANGLE = 4 * np.pi  # rad: |origin_rpy| per component, two turns either way
MAX_GRAVITY = 1e3  # m/s^2, about 100 g
LENGTH = {"bound": MAX_LENGTH, "what": f"entries must be at most {MAX_LENGTH:g} m in size"}
ANGLE = {"bound": MAX_ANGLE, "what": "angles must be within +-4 pi rad (two turns either way)"}
AXIS = {"bound": MAX_AXIS, "what": f"entries must be at most {MAX_AXIS:g} in size (a direction, e.g. [0, 0, 1])"}
