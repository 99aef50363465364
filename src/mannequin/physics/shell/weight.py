"""The layers' own weight: a constant load per vertex, along -z (REP 103: z up).

A face of rest area A [m^2] and layers of total thickness sum h [m] and density rho [kg/m^3]
has the mass rho sum(h) A, lumped equally on its three vertices; vertex v carries
f_v = -g m_v e_z [N].  Its potential, from the rest positions X, is

    E = -sum_v f_v . (x_v - X_v)   [J],

with gradient -f_v and no Hessian: the load does not change with the shape.
"""

from __future__ import annotations

import numpy as np

#: silicone skin and patches [kg/m^3]
SILICONE_DENSITY_KG_M3 = 1070.0
#: standard gravity [m/s^2]
GRAVITY_M_S2 = 9.81


def layer_weight_n(
    n_vertices, faces, area_m2, thickness_m, density_kg_m3=SILICONE_DENSITY_KG_M3, gravity_m_s2=GRAVITY_M_S2
):
    """(N, 3) [N]: the weight of the layers (thickness_m (F, K) per face and layer) lumped on
    the vertices, along -z."""
    mass = density_kg_m3 * np.asarray(thickness_m, float).sum(axis=1) * np.asarray(area_m2, float) / 3.0
    f = np.zeros((n_vertices, 3))
    f[:, 2] = -gravity_m_s2 * np.bincount(np.asarray(faces).ravel(), weights=np.repeat(mass, 3), minlength=n_vertices)
    return f


def energy(x, x_rest, load_n):
    """Potential [J] of the constant load load_n (N, 3) [N] at positions x, zero at x_rest."""
    return -float(np.sum(load_n * (np.asarray(x, float) - x_rest)))


def gradient(load_n):
    """dE/dx (N, 3) [N] of the constant load."""
    return -load_n
