"""Orientations as rotation-matrix columns: the same for q and -q, continuous where quaternions flip sign, in place
of the quaternion in a flat state, and bad starts refused by name."""

import numpy as np
import pytest

from membot.rotations import matrix6_to_quat, moved_index, quat_to_matrix6, replace_quaternions


def yaw_quat(angle: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)])


def test_matrix_columns_are_the_rotation_and_ignore_the_quaternions_sign():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(100, 4))
    m = quat_to_matrix6(q)
    np.testing.assert_allclose(m, quat_to_matrix6(-q), atol=1e-12)
    np.testing.assert_allclose(m, quat_to_matrix6(3.0 * q), atol=1e-12)  # any norm
    first, second = m[:, :3], m[:, 3:]
    np.testing.assert_allclose(np.linalg.norm(first, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose((first * second).sum(1), 0.0, atol=1e-12)
    a = 0.7  # a turn about the vertical: columns (cos, sin, 0) and (-sin, cos, 0)
    np.testing.assert_allclose(quat_to_matrix6(yaw_quat(a)), [np.cos(a), np.sin(a), 0, -np.sin(a), np.cos(a), 0],
                               atol=1e-12)


def test_a_yaw_through_the_quaternions_sign_flip_moves_the_matrix_a_little():
    # robosuite's placements write yaw r in [0, 2 pi) as (0, 0, sin(r / 2), cos(r / 2)): r just above 0 and just
    # below 2 pi are nearly the same turn, with w = +1 and w = -1
    near, far = yaw_quat(0.01), yaw_quat(2 * np.pi - 0.01)
    assert np.abs(near - far).max() > 1.9
    assert np.abs(quat_to_matrix6(near) - quat_to_matrix6(far)).max() < 0.03


def test_quaternions_in_a_state_become_six_entries_in_place():
    rng = np.random.default_rng(1)
    state = rng.normal(size=(5, 23)).astype(np.float32)
    starts = [3, 12, 19]
    out = replace_quaternions(state, starts)
    assert out.shape == (5, 29) and out.dtype == np.float32
    np.testing.assert_array_equal(out[:, :3], state[:, :3])
    np.testing.assert_allclose(out[:, 3:9], quat_to_matrix6(state[:, 3:7]), atol=1e-6)
    np.testing.assert_array_equal(out[:, 9:14], state[:, 7:12])
    np.testing.assert_allclose(out[:, 14:20], quat_to_matrix6(state[:, 12:16]), atol=1e-6)
    np.testing.assert_array_equal(out[:, 20:23], state[:, 16:19])
    np.testing.assert_allclose(out[:, 23:], quat_to_matrix6(state[:, 19:23]), atol=1e-6)
    # key boundaries (never inside a quaternion) move by 2 per quaternion before them
    assert [moved_index(i, starts) for i in (0, 3, 7, 9, 23)] == [0, 3, 9, 11, 29]


@pytest.mark.parametrize("starts", [[20], [3, 5], [-1]])
def test_quaternion_starts_that_do_not_fit_the_state_are_refused(starts):
    with pytest.raises(ValueError, match=r"quaternion starts .* do not fit a state of 23 entries"):
        replace_quaternions(np.zeros((2, 23)) + 1.0, starts)


def test_an_unset_quaternion_stays_zero_and_a_wrong_size_is_refused():
    # robosuite's relative sensors read all zeros on the first frame of an episode, as a dropped frame does
    out = quat_to_matrix6(np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]))
    np.testing.assert_array_equal(out, [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 1, 0]])
    with pytest.raises(ValueError, match="vectors of 4"):
        quat_to_matrix6(np.zeros(3))


def test_matrix_columns_give_back_the_quaternion_up_to_its_sign():
    rng = np.random.default_rng(2)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1  # the inverse picks w >= 0 of the two signs
    np.testing.assert_allclose(matrix6_to_quat(quat_to_matrix6(q)), q, atol=1e-9)
    noisy = quat_to_matrix6(q) + rng.normal(scale=1e-3, size=(500, 6))  # columns a little off orthonormal
    assert np.abs(matrix6_to_quat(noisy) - q).max() < 1e-2
    half = np.array([0.0, 0.0, 1.0, 0.0])  # w = 0, where robosuite's entries flip sign
    np.testing.assert_allclose(np.abs(matrix6_to_quat(quat_to_matrix6(half))), half, atol=1e-12)
    assert not matrix6_to_quat(np.zeros((3, 6))).any()  # a dropped frame stays the zero quaternion
    with pytest.raises(ValueError, match="vectors of 6"):
        matrix6_to_quat(np.zeros(4))
