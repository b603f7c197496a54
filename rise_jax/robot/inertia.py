"""Inertia tensors of rigid bodies: the physical-validity check, rotation, and the
combination of rigidly joined bodies (parallel-axis theorem).

Plain NumPy on constants: model loading uses these, before anything is traced. The model
files check every inertia with :func:`check_inertia`; the URDF importer also uses
:func:`combine` to merge links joined by fixed joints into one body.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class RigidBody(NamedTuple):
    """Mass properties of one body, expressed in some reference frame F."""

    mass: float  # kg
    com: np.ndarray  # (3,) m, CoM in F
    inertia: np.ndarray  # (3, 3) kg m^2, about the CoM, axes of F


def check_inertia(inertia: np.ndarray, fail) -> None:
    """Physical inertia: symmetric, PSD, principal moments obey the triangle inequality."""
    scale = max(float(np.max(np.abs(inertia))), 1e-300)
    tol = 1e-9 * scale
    if np.max(np.abs(inertia - inertia.T)) > tol:
        fail("must be symmetric")
    moments = np.linalg.eigvalsh(0.5 * (inertia + inertia.T))
    if moments[0] < -tol:
        fail(f"must be positive semi-definite (principal moments {moments.tolist()})")
    a, b, c = moments
    if a + b < c - tol:
        fail(f"principal moments {moments.tolist()} violate the triangle inequality I1 + I2 >= I3")


def transformed(body: RigidBody, rotation: np.ndarray, translation: np.ndarray) -> RigidBody:
    """The body expressed in frame G, given F's pose in G (x_G = rotation x_F + translation).

    The CoM moves with the frame; the inertia about the CoM only turns: R I R^T.
    """
    rotation = np.asarray(rotation, np.float64)
    return RigidBody(
        body.mass,
        rotation @ np.asarray(body.com, np.float64) + np.asarray(translation, np.float64),
        rotation @ np.asarray(body.inertia, np.float64) @ rotation.T,
    )


def combine(bodies) -> RigidBody:
    """One rigid body of several, all expressed in the same frame.

    Mass adds, the CoM is the mass-weighted mean, and each inertia moves to the common CoM
    by the parallel-axis theorem, I + m (|d|^2 1 - d d^T) with d the offset of its CoM.
    A massless set (frames only) has its CoM at the frame origin.
    """
    bodies = list(bodies)
    mass = float(sum(b.mass for b in bodies))
    if mass > 0:
        com = sum(b.mass * np.asarray(b.com, np.float64) for b in bodies) / mass
    else:
        com = np.zeros(3)
    inertia = np.zeros((3, 3))
    for b in bodies:
        d = np.asarray(b.com, np.float64) - com
        inertia = inertia + np.asarray(b.inertia, np.float64) + b.mass * (d @ d * np.eye(3) - np.outer(d, d))
    return RigidBody(mass, com, 0.5 * (inertia + inertia.T))
