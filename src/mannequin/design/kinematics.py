"""Deformation gradients, polar decomposition, rigid fits and rotation means (paper II.B-D).

All functions are vectorised over leading axes and use SI units (metres).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def triangle_frames(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(..., m, 3, 3) frames ``[e1, e2, n]`` (columns) of triangles, ``n = e1 x e2 / sqrt|e1 x e2|``.

    Scaling the normal by ``1/sqrt(|e1 x e2|)`` (Sumner & Popovic 2004) makes the
    third column stretch like the in-plane ones, so ``F`` is well defined for surfaces.
    """
    x = np.asarray(vertices)
    a = x[..., faces[:, 0], :]
    e1 = x[..., faces[:, 1], :] - a
    e2 = x[..., faces[:, 2], :] - a
    n = np.cross(e1, e2)
    n = n / np.sqrt(np.linalg.norm(n, axis=-1, keepdims=True))
    return np.stack([e1, e2, n], axis=-1)


def deformation_gradients(rest: np.ndarray, deformed: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per-triangle ``F`` with ``F [e1, e2, n]_rest = [e1, e2, n]_deformed`` (same topology).

    ``rest`` (n, 3); ``deformed`` (..., n, 3); returns (..., m, 3, 3).  This is eq. (3)
    for a surface: ``F = dx/dX`` restricted to the triangle plus its normal.
    """
    v0 = triangle_frames(rest, faces)
    v1 = triangle_frames(deformed, faces)
    return v1 @ np.linalg.inv(v0)


def polar(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right polar decomposition ``F = R S`` (R rotation, det +1; S symmetric) via batched SVD.

    ``F = U diag(s) V^T`` gives ``R = U V^T`` and ``S = V diag(s) V^T``; when
    ``det F < 0`` the smallest singular value's sign goes into ``S`` so R stays
    proper.  Equals ``scipy.linalg.polar(F, side='right')`` for ``det F > 0``.
    """
    U, s, Vt = np.linalg.svd(F)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    s = s.copy()
    s[..., 2] *= d
    R = U @ Vt
    S = np.swapaxes(Vt, -1, -2) @ (s[..., :, None] * Vt)
    return R, S


def rigid_fit(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid motion ``(R, t)`` with ``q ~ R p + t`` (eq. 6-7, Kabsch).

    ``P``, ``Q``: (..., k, 3) paired points.  With centred 3 x k matrices,
    ``P Q^T = U Sigma V^T``, ``R = V diag(1, 1, d) U^T``, ``d = sign det(V U^T)``,
    ``t = q_bar - R p_bar``.
    """
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    if P.shape != Q.shape or P.shape[-1] != 3 or P.shape[-2] < 3:
        raise ValueError(f"rigid_fit needs paired (k>=3, 3) point sets, got {P.shape} and {Q.shape}")
    pb, qb = P.mean(axis=-2, keepdims=True), Q.mean(axis=-2, keepdims=True)
    H = np.swapaxes(P - pb, -1, -2) @ (Q - qb)  # = P Q^T for column-point matrices
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    d = np.sign(np.linalg.det(V @ np.swapaxes(U, -1, -2)))
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[..., 2, 2] = d
    R = V @ D @ np.swapaxes(U, -1, -2)
    t = qb[..., 0, :] - np.einsum("...ij,...j->...i", R, pb[..., 0, :])
    return R, t


def rotation_distance(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Eq. (9): ``d(Ra, Rb) = ||log(Ra^T Rb)||_F / sqrt(2)`` = the rotation angle (rad)."""
    rel = np.swapaxes(Ra, -1, -2) @ Rb
    return np.linalg.norm(Rotation.from_matrix(rel.reshape(-1, 3, 3)).as_rotvec(), axis=-1).reshape(rel.shape[:-2])


def karcher_mean(R: np.ndarray, tol: float = 1e-12, max_iter: int = 100) -> np.ndarray:
    """Eq. (8): the rotation minimising the sum of squared distances (9) to ``R`` (k, 3, 3).

    Riemannian gradient descent on SO(3): ``M <- M exp(mean_k log(M^T R_k))``,
    started at the chordal (projected arithmetic) mean.
    """
    R = np.asarray(R, float)
    if R.ndim != 3 or R.shape[1:] != (3, 3) or len(R) == 0:
        raise ValueError(f"karcher_mean needs (k, 3, 3) rotations, got {R.shape}")
    M = polar(R.mean(axis=0))[0]
    for _ in range(max_iter):
        step = Rotation.from_matrix(np.swapaxes(M, -1, -2) @ R).as_rotvec().mean(axis=0)
        M = M @ Rotation.from_rotvec(step).as_matrix()
        if np.linalg.norm(step) < tol:
            break
    return M


def mean_direction(t: np.ndarray) -> np.ndarray:
    """Eq. (10): ``sum_k e_k / |sum_k e_k|`` with ``e_k = t_k / |t_k|`` (zero vectors skipped)."""
    t = np.asarray(t, float)
    n = np.linalg.norm(t, axis=-1, keepdims=True)
    e = np.where(n > 1e-12, t / np.where(n > 1e-12, n, 1.0), 0.0)
    s = e.sum(axis=0)
    ns = np.linalg.norm(s)
    if ns < 1e-12:
        raise ValueError("push directions cancel out: no mean direction")
    return s / ns


def strokes(q_bar: np.ndarray, p_bar: np.ndarray, t_bar: np.ndarray) -> np.ndarray:
    """Eq. (11): ``d_k = (q_bar_k - p_bar) . t_bar`` (metres)."""
    return (np.asarray(q_bar) - np.asarray(p_bar)) @ np.asarray(t_bar)
