"""Orientations in a flat state vector: robosuite's x y z w quaternions, or the first two columns of their rotation
matrices.

A quaternion and its negative are the same orientation. robosuite keeps a relative quaternion's w >= 0, so near a
half turn its other entries take either sign (Square's nut-to-hand quaternion: each sign in half the demo frames),
and two nearly equal states sit far apart as inputs. The rotation matrix is the same for both signs and continuous
in the orientation; its first two columns (Zhou et al., "On the Continuity of Rotation Representations in Neural
Networks", 2019) determine it.
"""

from __future__ import annotations

import numpy as np

ROTATIONS = ("quat", "matrix")  # how a converted dataset and its env write each orientation
QUAT_SIZE, MATRIX_SIZE = 4, 6


def check_rotations(rotations: str) -> None:
    if rotations not in ROTATIONS:
        raise ValueError(f"rotations={rotations!r} must be one of {ROTATIONS}")


def quat_to_matrix6(quat_xyzw: np.ndarray) -> np.ndarray:
    """(..., 4) x y z w quaternions of any norm -> (..., 6): the rotation matrix's first column, then its second;
    the same for q and -q. An all-zero quaternion (robosuite's relative sensors before their first update, a dropped
    frame) gives zeros."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if q.shape[-1] != QUAT_SIZE:
        raise ValueError(f"quaternions must be vectors of 4 (x y z w); got shape {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    unit = np.divide(q, norm, out=np.zeros_like(q), where=norm > 0)
    x, y, z, w = np.moveaxis(unit, -1, 0)
    first = [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)]
    second = [2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)]
    return np.where(norm > 0, np.stack(first + second, axis=-1), 0.0)


def matrix6_to_quat(matrix6: np.ndarray) -> np.ndarray:
    """(..., 6) first two rotation-matrix columns -> (..., 4) x y z w unit quaternions with w >= 0, the inverse of
    ``quat_to_matrix6`` up to the quaternion's sign: the columns are made orthonormal first (Gram-Schmidt), the third
    is their cross product, and SciPy turns the matrix into a quaternion. All-zero entries (a dropped frame) give the
    zero quaternion."""
    from scipy.spatial.transform import Rotation

    m = np.asarray(matrix6, dtype=np.float64)
    if m.shape[-1] != MATRIX_SIZE:
        raise ValueError(f"matrix columns must be vectors of 6 (two columns of 3); got shape {m.shape}")
    a, b = m[..., :3], m[..., 3:]
    norm = np.linalg.norm(a, axis=-1, keepdims=True)
    present = norm[..., 0] > 0
    c1 = a / np.where(norm > 0, norm, 1.0)
    b = b - (c1 * b).sum(-1, keepdims=True) * c1
    c2 = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    r = np.stack([c1, c2, np.cross(c1, c2)], axis=-1)  # the columns
    r = np.where(present[..., None, None], r, np.eye(3))  # a dropped frame: any rotation, zeroed below
    q = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat(canonical=True).reshape(*r.shape[:-2], QUAT_SIZE)
    return np.where(present[..., None], q, 0.0)


def replace_quaternions(state: np.ndarray, starts: list[int]) -> np.ndarray:
    """``state`` (..., D) with the quaternion at each index of ``starts`` replaced by its six matrix entries, in
    place order: (..., D + 2 * len(starts)), float32."""
    state = np.asarray(state)
    bounds = sorted(starts)
    if any(b + QUAT_SIZE > state.shape[-1] or b < 0 for b in bounds) or any(
            b2 < b1 + QUAT_SIZE for b1, b2 in zip(bounds, bounds[1:], strict=False)):
        raise ValueError(f"quaternion starts {starts} do not fit a state of {state.shape[-1]} entries "
                         "(each needs 4, without overlap)")
    pieces, prev = [], 0
    for b in bounds:
        pieces += [state[..., prev:b], quat_to_matrix6(state[..., b:b + QUAT_SIZE])]
        prev = b + QUAT_SIZE
    pieces.append(state[..., prev:])
    return np.concatenate(pieces, axis=-1).astype(np.float32)


def moved_index(index: int, starts: list[int]) -> int:
    """Where the entry at ``index`` of the quaternion state (one outside any quaternion, e.g. a key's boundary) sits
    once the quaternions at ``starts`` are matrices."""
    return index + (MATRIX_SIZE - QUAT_SIZE) * sum(1 for s in starts if s + QUAT_SIZE <= index)
