"""A thin elastic layer between the shell and a held face, as springs per vertex (a Winkler
foundation with in-plane shear).

A layer of thickness t [m], shear modulus mu and Lame lambda [Pa], bonded between a rigid face
and the shell, resists a relative displacement u [m] of the shell's reference surface per unit
area with a traction

    tau_t = k_t u_t  (in-plane; simple shear: mu u_t / t, exact for neo-Hookean at any shear),
    tau_n = k_n u_n  (normal; uniaxial stress: E u_n / t, E = mu (3 lambda + 2 mu) / (lambda + mu)),

so vertex v of lumped area A_v [m^2] and rest normal n_v is tied to its anchor (a vertex that
moves with the held face) by

    E_v = 1/2 r^T K_v r,   r = (x_v - x_anchor) - (X_v - X_anchor),
    K_v = A_v (k_t (I - n n^T) + k_n n n^T)   [N/m].

Layers in series (the held layer, then the shell's own lower part down to its reference
surface) add compliances: 1/k = sum 1/k_i.  ``shell_lower_half`` gives the lower half of a
shell layer: its shear stress falls linearly from the bonded face to the free top, so the
reference surface slips 3 t tau / (8 mu) over the bond; its normal stress is uniform.

The normal stiffness is the unconfined one: the load a held face passes to the shell enters
at the layer's free edge (the square sample's patch rim), where the layer bulges sideways.
Far from an edge a bonded layer is confined, (lambda + 2 mu) / t, 3.8 times stiffer at
nu = 0.45; there the load is small.  Neither constant resolves the rim itself: its peel is
carried within about a layer thickness, which a per-vertex spring does not represent.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .laminate import youngs_poisson


class Springs(NamedTuple):
    """Springs between vertex pairs: pairs (S, 2) (vertex, anchor), stiffness (S, 3, 3) [N/m]
    symmetric positive semidefinite; the rest offset is the pair's rest difference."""

    pairs: np.ndarray
    stiffness: np.ndarray


def no_springs() -> Springs:
    """No springs (S = 0)."""
    return Springs(np.zeros((0, 2), np.int64), np.zeros((0, 3, 3)))


def layer_stiffness(thickness_m, mu_pa, lam_pa):
    """(k_t, k_n) [N/m^3] of a bonded layer: mu / t and E / t."""
    t = float(thickness_m)
    return float(mu_pa) / t, float(youngs_poisson(mu_pa, lam_pa)[0]) / t


def shell_lower_half(thickness_m, mu_pa, lam_pa):
    """(k_t, k_n) [N/m^3] of a shell layer between its bonded lower face and its mid-surface:
    8 mu / (3 t) (shear stress falling linearly to the free top) and 2 E / t."""
    t = float(thickness_m)
    return 8.0 * float(mu_pa) / (3.0 * t), 2.0 * float(youngs_poisson(mu_pa, lam_pa)[0]) / t


def in_series(*stiffnesses):
    """(k_t, k_n) of layers in series: compliances add."""
    k = np.asarray(stiffnesses, float)
    return tuple(1.0 / np.sum(1.0 / k, axis=0))


def vertex_stiffness(area_m2, normal, k_t, k_n):
    """K_v (S, 3, 3) [N/m] = A_v (k_t (I - n n^T) + k_n n n^T) for lumped areas (S,) and unit
    rest normals (S, 3)."""
    n = np.asarray(normal, float)
    nn = np.einsum("si,sj->sij", n, n)
    return np.asarray(area_m2, float)[:, None, None] * (k_t * (np.eye(3) - nn) + k_n * nn)


def _stretch(x, x_rest, springs):
    a, b = springs.pairs[:, 0], springs.pairs[:, 1]
    return (x[a] - x[b]) - (x_rest[a] - x_rest[b])


def energy(x, x_rest, springs):
    """Energy per spring (S,) [J] at positions x (N, 3) [m]."""
    r = _stretch(x, x_rest, springs)
    return 0.5 * np.einsum("si,sij,sj->s", r, springs.stiffness, r)


def gradient(x, x_rest, springs):
    """Per spring, the gradient (S, 6) [N] by (x_vertex, x_anchor): (K r, -K r)."""
    f = np.einsum("sij,sj->si", springs.stiffness, _stretch(x, x_rest, springs))
    return np.concatenate([f, -f], 1)


def hessian(springs):
    """Per spring, the constant Hessian (S, 6, 6) [N/m] = [[K, -K], [-K, K]]."""
    k = springs.stiffness
    return np.concatenate([np.concatenate([k, -k], 2), np.concatenate([-k, k], 2)], 1)
