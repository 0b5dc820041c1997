"""The mirror of a film's walls: R = diag(1, 1, -1) acting on positions, vectors, tensors
and the stresslets' five coordinates, and the doubled box (fcm.walls, docs/film.md)."""

from __future__ import annotations

import numpy as np

MIRROR = np.array([1.0, 1.0, -1.0])  # R, as a vector of signs
# R T R of a symmetric traceless T in engine.STRESSLET_BASIS coordinates: xz and yz flip
MIRROR_FIVE = np.array([1.0, 1.0, 1.0, -1.0, -1.0])
_TENSOR_SIGNS = np.outer(MIRROR, MIRROR)


def doubled_box(box) -> np.ndarray:
    """The periodic box whose mirror-symmetric flows are the film's: (Lx, Ly, 2 Lz)."""
    b = np.broadcast_to(np.asarray(box, float), (3,)).copy()
    b[2] *= 2.0
    return b


def mirror_positions(Y: np.ndarray) -> np.ndarray:
    """(2N, 3): the particles then their images (x, y, -z)."""
    Y = np.asarray(Y, float)
    return np.concatenate([Y, Y * MIRROR])


def with_images(A: np.ndarray | None, kind: str) -> np.ndarray | None:
    """Per-particle array A and its images' after it: kind "vector" (R a), "tensor" (R T R),
    "five" (R T R in five coordinates), "flag" (the same)."""
    if A is None:
        return None
    A = np.asarray(A)
    if kind == "vector":
        image = A * MIRROR
    elif kind == "tensor":
        image = A * _TENSOR_SIGNS
    elif kind == "five":
        image = A * MIRROR_FIVE
    elif kind == "flag":
        image = A
    else:
        raise ValueError(f"unknown kind {kind!r}")
    return np.concatenate([A, image])
