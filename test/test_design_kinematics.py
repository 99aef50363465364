"""Deformation gradients, polar decomposition, rigid fit (eq. 6-7), SO(3) mean (eq. 8-9),
push direction and strokes (eq. 10-11)."""

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from mannequin.design import kinematics as K


def test_rigid_fit_recovers_known_motion():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(50, 3)) * 0.1
    R = Rotation.from_rotvec([0.3, -0.8, 0.5]).as_matrix()
    t = np.array([0.01, -0.2, 0.05])
    Q = P @ R.T + t
    Rf, tf = K.rigid_fit(P, Q)
    np.testing.assert_allclose(Rf, R, atol=1e-9)
    np.testing.assert_allclose(tf, t, atol=1e-9)


def test_rigid_fit_reflection_guard_and_batch():
    # nearly planar points with noise: the fit stays a proper rotation (d = sign det)
    rng = np.random.default_rng(1)
    P = np.c_[rng.normal(size=(30, 2)), 1e-6 * rng.normal(size=30)]
    Rs = Rotation.random(4, random_state=2).as_matrix()
    Q = np.einsum("kij,nj->kni", Rs, P)
    Rf, tf = K.rigid_fit(np.broadcast_to(P, Q.shape), Q)
    assert np.allclose(np.linalg.det(Rf), 1.0)
    np.testing.assert_allclose(Rf, Rs, atol=1e-5)
    with pytest.raises(ValueError, match="paired"):
        K.rigid_fit(P[:2], Q[0, :2])


def test_karcher_mean_of_symmetric_spread_returns_centre():
    centre = Rotation.from_rotvec([0.2, 0.4, -0.1]).as_matrix()
    axes = np.vstack([np.eye(3), -np.eye(3)]) * 0.35  # +-0.35 rad about the three axes
    R = np.array([centre @ Rotation.from_rotvec(a).as_matrix() for a in axes])
    M = K.karcher_mean(R)
    np.testing.assert_allclose(M, centre, atol=1e-10)
    # eq. (9) is the rotation angle: every sample is 0.35 rad from the mean
    np.testing.assert_allclose(K.rotation_distance(np.broadcast_to(M, R.shape), R), 0.35, atol=1e-10)


def test_karcher_mean_minimises_eq8():
    R = Rotation.from_rotvec(np.random.default_rng(3).normal(size=(20, 3)) * 0.3).as_matrix()
    M = K.karcher_mean(R)

    def cost(X):
        return np.sum(K.rotation_distance(np.broadcast_to(X, R.shape), R) ** 2)

    for w in np.eye(3) * 1e-3:
        for s in (1, -1):
            assert cost(M @ Rotation.from_rotvec(s * w).as_matrix()) > cost(M)


def test_polar_decomposition_properties_and_scipy_agreement():
    rng = np.random.default_rng(4)
    F = np.eye(3) + 0.4 * rng.normal(size=(200, 3, 3))
    F = F[np.linalg.det(F) > 0]
    R, S = K.polar(F)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(R @ S, F, atol=1e-12)
    np.testing.assert_allclose(S, np.swapaxes(S, 1, 2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(S) > 0)
    for f, r, s in zip(F[:10], R[:10], S[:10]):
        rs, ss = scipy.linalg.polar(f, side="right")
        np.testing.assert_allclose(r, rs, atol=1e-10)
        np.testing.assert_allclose(s, ss, atol=1e-10)


def test_deformation_gradient_of_affine_map_is_exact():
    rng = np.random.default_rng(5)
    X = rng.normal(size=(40, 3))
    faces = np.array([[i, i + 1, i + 2] for i in range(0, 36, 3)])
    R = Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix()
    # in-plane stretch + rotation: the affine gradient is recovered on each triangle
    # along its plane; a pure rotation is recovered exactly (normal scaling is consistent)
    F = K.deformation_gradients(X, X @ R.T + 0.3, faces)
    np.testing.assert_allclose(F, np.broadcast_to(R, F.shape), atol=1e-12)
    F2 = K.deformation_gradients(X, 2.0 * X, faces)
    np.testing.assert_allclose(F2, np.broadcast_to(2.0 * np.eye(3), F2.shape), atol=1e-12)


def test_mean_direction_and_strokes():
    t = np.array([[0.0, 0.0, 0.004], [0.0, 0.003, 0.003], [0.0, -0.003, 0.003]])
    np.testing.assert_allclose(K.mean_direction(t), [0.0, 0.0, 1.0], atol=1e-12)
    q = np.array([[0.0, 0.0, 0.01], [0.0, 0.02, 0.0]])
    np.testing.assert_allclose(K.strokes(q, np.zeros(3), np.array([0.0, 0.0, 1.0])), [0.01, 0.0])
    with pytest.raises(ValueError, match="cancel"):
        K.mean_direction(np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
