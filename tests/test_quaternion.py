"""Quaternion algebra checked against its definitions and against scipy's Rotation.

Conventions (DESIGN.md): Hamilton, scalar first (w, x, y, z), v_ned = q ⊗ v_body ⊗ q*, ZYX Euler.
scipy's Rotation is scalar LAST unless ``scalar_first=True`` is passed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from eigenquad_core import quaternion as quat

RNG_SEED = 20240611


def random_quats(n: int, seed: int = RNG_SEED) -> list[tuple[float, float, float, float]]:
    """Uniformly distributed unit quaternions (both signs of w)."""
    rng = np.random.default_rng(seed)
    qs = rng.normal(size=(n, 4))
    qs /= np.linalg.norm(qs, axis=1, keepdims=True)
    return [tuple(float(v) for v in q) for q in qs]


def to_scipy(q) -> Rotation:
    return Rotation.from_quat(np.asarray(q), scalar_first=True)


def assert_quat_close(a, b, tol):
    """Equal as 4-vectors (not just as rotations: the sign of q matters here)."""
    assert np.max(np.abs(np.subtract(a, b))) < tol, (a, b)


def test_mul_associative_and_identity():
    qs = random_quats(300)
    worst = 0.0
    for a, b, c in zip(qs[0::3], qs[1::3], qs[2::3], strict=True):
        left = quat.mul(quat.mul(a, b), c)
        right = quat.mul(a, quat.mul(b, c))
        worst = max(worst, float(np.max(np.abs(np.subtract(left, right)))))
        assert_quat_close(quat.mul(a, quat.IDENTITY), a, 1e-15)
        assert_quat_close(quat.mul(quat.IDENTITY, a), a, 1e-15)
    assert worst < 1e-14


def test_mul_is_hamilton_product():
    # Hamilton's rules i² = j² = k² = ijk = −1, ij = k, jk = i, ki = j (and ji = −k).
    i, j, k = (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)
    minus_one = (-1.0, 0.0, 0.0, 0.0)
    for e in (i, j, k):
        assert quat.mul(e, e) == minus_one
    assert quat.mul(i, j) == k
    assert quat.mul(j, k) == i
    assert quat.mul(k, i) == j
    assert quat.mul(j, i) == (0.0, 0.0, 0.0, -1.0)
    assert quat.mul(quat.mul(i, j), k) == minus_one


def test_conj_is_inverse():
    for q in random_quats(200):
        assert_quat_close(quat.mul(q, quat.conj(q)), quat.IDENTITY, 1e-15)
        assert_quat_close(quat.mul(quat.conj(q), q), quat.IDENTITY, 1e-15)


def test_rotate_matches_matrix_and_sandwich_product():
    rng = np.random.default_rng(1)
    for q in random_quats(200):
        v = tuple(float(x) for x in rng.normal(size=3))
        r = np.array(quat.as_matrix(q))
        # R is a proper rotation.
        assert np.max(np.abs(r @ r.T - np.eye(3))) < 1e-14
        assert abs(np.linalg.det(r) - 1.0) < 1e-14
        rotated = quat.rotate(q, v)
        assert np.max(np.abs(np.subtract(rotated, r @ v))) < 1e-14
        # The definition: (0, v') = q ⊗ (0, v) ⊗ q*.
        sandwich = quat.mul(quat.mul(q, (0.0,) + v), quat.conj(q))
        assert abs(sandwich[0]) < 1e-14
        assert np.max(np.abs(np.subtract(rotated, sandwich[1:]))) < 1e-14
        assert np.max(np.abs(np.subtract(quat.rotate_inverse(q, rotated), v))) < 1e-14


def test_rotate_matches_scipy():
    rng = np.random.default_rng(2)
    qs = random_quats(500)
    vs = rng.normal(size=(500, 3))
    mine = np.array([quat.rotate(q, tuple(v)) for q, v in zip(qs, vs, strict=True)])
    ref = to_scipy(qs).apply(vs)
    assert np.max(np.abs(mine - ref)) < 1e-13
    mats = np.array([quat.as_matrix(q) for q in qs])
    assert np.max(np.abs(mats - to_scipy(qs).as_matrix())) < 1e-14


def test_known_rotations_in_ned_frd():
    # Yaw +90° (nose from north to east, clockwise seen from above in NED): body x -> NED y (east).
    q = quat.from_euler(0.0, 0.0, math.pi / 2)
    assert np.allclose(quat.rotate(q, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0), atol=1e-15)
    # Pitch +90° (nose up): body x -> NED -z (up).
    q = quat.from_euler(0.0, math.pi / 2, 0.0)
    assert np.allclose(quat.rotate(q, (1.0, 0.0, 0.0)), (0.0, 0.0, -1.0), atol=1e-15)
    # Roll +90° (right wing down): body y -> NED +z (down).
    q = quat.from_euler(math.pi / 2, 0.0, 0.0)
    assert np.allclose(quat.rotate(q, (0.0, 1.0, 0.0)), (0.0, 0.0, 1.0), atol=1e-15)


def test_euler_round_trip_and_scipy_zyx():
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(500):
        roll = rng.uniform(-math.pi + 1e-3, math.pi - 1e-3)
        pitch = rng.uniform(-1.4, 1.4)  # away from gimbal lock at ±90°
        yaw = rng.uniform(-math.pi + 1e-3, math.pi - 1e-3)
        q = quat.from_euler(roll, pitch, yaw)
        assert abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-15
        back = quat.as_euler(q)
        worst = max(worst, float(np.max(np.abs(np.subtract(back, (roll, pitch, yaw))))))
        # Intrinsic Z-Y-X (scipy's upper case) is q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll).
        ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat(scalar_first=True)
        assert quat.angle_between(q, tuple(ref)) < 1e-7
        qz = quat.from_rotation_vector((0.0, 0.0, yaw))
        qy = quat.from_rotation_vector((0.0, pitch, 0.0))
        qx = quat.from_rotation_vector((roll, 0.0, 0.0))
        assert_quat_close(quat.mul(quat.mul(qz, qy), qx), q, 1e-14)
    assert worst < 1e-12


def test_rotation_vector_round_trip():
    rng = np.random.default_rng(4)
    for _ in range(500):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0.0, 6.2)  # the log map returns angles in [0, 2π)
        rv = tuple(float(c) for c in axis * angle)
        q = quat.from_rotation_vector(rv)
        assert abs(q[0] - math.cos(angle / 2)) < 1e-15
        assert np.max(np.abs(np.subtract(quat.as_rotation_vector(q), rv))) < 1e-12
        if angle < math.pi - 1e-6:
            ref = to_scipy(q).as_rotvec()
            assert np.max(np.abs(np.subtract(rv, ref))) < 1e-12
    # Quaternion -> vector -> quaternion keeps the sign of w.
    for q in random_quats(200, seed=5):
        back = quat.from_rotation_vector(quat.as_rotation_vector(q))
        assert_quat_close(back, q, 1e-13)
    # Tiny angles take the series branch and still give a unit quaternion of the right angle.
    q = quat.from_rotation_vector((1e-13, -2e-13, 3e-13))
    assert abs(sum(c * c for c in q) - 1.0) < 1e-15
    assert np.allclose(quat.as_rotation_vector(q), (1e-13, -2e-13, 3e-13), rtol=1e-9, atol=0)


@pytest.mark.parametrize("omega", [(3.0, -2.0, 1.5), (0.0, 0.0, 7.0), (-0.4, 0.9, 0.05)])
def test_derivative_integrates_to_body_rotation(omega):
    """q̇ = ½ q ⊗ (0, ω) with constant body rate ω gives q(t) = q0 ⊗ exp(ω t)."""
    q0 = quat.from_euler(0.3, -0.5, 2.0)
    t_end = 2.0

    def rhs(_t, y):
        return quat.derivative(tuple(y), omega)

    sol = solve_ivp(rhs, (0.0, t_end), q0, method="DOP853", rtol=1e-13, atol=1e-14,
                    dense_output=True)
    assert sol.success
    for t in (0.25, 1.0, t_end):
        expected = quat.mul(q0, quat.from_rotation_vector(tuple(w * t for w in omega)))
        assert_quat_close(sol.sol(t), expected, 1e-9)
    # Body rate, not NED rate: the other order differs for non-parallel q0 and ω.
    wrong = quat.mul(quat.from_rotation_vector(tuple(w * t_end for w in omega)), q0)
    assert np.max(np.abs(sol.y[:, -1] - np.array(wrong))) > 1e-3


def test_angle_between_and_from_two_vectors():
    rng = np.random.default_rng(6)
    qs = random_quats(100, seed=7)
    for a, b in zip(qs[0::2], qs[1::2], strict=True):
        ref = (to_scipy(a).inv() * to_scipy(b)).magnitude()
        assert abs(quat.angle_between(a, b) - ref) < 1e-7
        assert abs(quat.angle_between(a, tuple(-c for c in a))) < 1e-7  # ±q: one attitude
    for _ in range(200):
        u, v = rng.normal(size=3), rng.normal(size=3)
        q = quat.from_two_vectors(tuple(u), tuple(v))
        moved = quat.rotate(q, tuple(u / np.linalg.norm(u)))
        assert np.max(np.abs(moved - v / np.linalg.norm(v))) < 1e-12
        # Shortest rotation: the angle between the vectors.
        angle = math.acos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1, 1))
        assert abs(quat.angle_between(quat.IDENTITY, q) - angle) < 1e-7
    q = quat.from_two_vectors((0.0, 0.0, 1.0), (0.0, 0.0, -2.0))
    assert np.allclose(quat.rotate(q, (0.0, 0.0, 1.0)), (0.0, 0.0, -1.0), atol=1e-15)


def test_body_rates_from_euler_rates_is_the_zyx_kinematics():
    """ω = W(φ, θ) [φ̇, θ̇, ψ̇]: the quaternion of the Euler angles moving at those rates changes
    as q̇ = ½ q ⊗ (0, ω) (paper (28)); checked by central differences away from gimbal lock."""
    rng = np.random.default_rng(RNG_SEED)
    h = 1e-6
    for _ in range(50):
        e = rng.uniform([-math.pi, -1.4, -math.pi], [math.pi, 1.4, math.pi])
        rates = rng.normal(size=3)
        plus = quat.from_euler(*(e + h * rates))
        minus = quat.from_euler(*(e - h * rates))
        q_dot = (np.array(plus) - np.array(minus)) / (2 * h)
        omega = quat.body_rates_from_euler_rates(e[0], e[1], tuple(rates))
        assert np.allclose(q_dot, quat.derivative(quat.from_euler(*e), omega), atol=1e-7)


def test_euler_kinematics_lose_rank_only_at_gimbal_lock():
    """det W = cos θ: at θ = 90° a roll rate and an equal yaw rate give the same body rate."""
    w = np.column_stack([quat.body_rates_from_euler_rates(0.3, 0.7, tuple(c))
                         for c in np.eye(3)])
    assert np.linalg.det(w) == pytest.approx(math.cos(0.7))
    a = quat.body_rates_from_euler_rates(0.3, math.pi / 2, (1.0, 0.0, 0.0))
    b = quat.body_rates_from_euler_rates(0.3, math.pi / 2, (0.0, 0.0, -1.0))
    assert np.allclose(a, b)


def test_vectorized_euler_forms_agree_with_the_scalar_ones_row_by_row():
    qs = random_quats(200, seed=11)
    eul = quat.as_euler_array(np.array(qs))
    for q, e in zip(qs, eul, strict=True):
        assert np.allclose(e, quat.as_euler(q), atol=1e-12)
    back = quat.from_euler_array(eul[:, 0], eul[:, 1], eul[:, 2])
    for q, b in zip(qs, back, strict=True):
        assert np.allclose(b, quat.from_euler(*quat.as_euler(q)), atol=1e-12)
        assert quat.angle_between(q, tuple(b)) < 1e-7  # round trip is the same attitude
    n = quat.normalize_array(np.array([[2.0, 0, 0, 0], [0, 0, 0, 0], [np.nan, 1, 0, 0]]))
    assert np.allclose(n, [[1, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]])
