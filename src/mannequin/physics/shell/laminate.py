"""Layer stacks of the shell: skin alone, skin bonded on patch, jamming bars as stiffeners.

A face carries layers l (bottom to top, z measured from the shell's reference surface
outward) of thickness h_l, shear modulus mu_l and Lame lambda_l.  Membrane: the layers
strain together, so their plane-stress neo-Hookean energies add (``membrane.py``).
Bending (small strain, bonded layers): plane-stress moduli Q_l = E_l / (1 - nu_l^2),
E = mu (3 lambda + 2 mu) / (lambda + mu), nu = lambda / (2 (lambda + mu)); the neutral
surface sits at

    z_n = sum Q_l h_l z_l / sum Q_l h_l            (z_l: the layer's mid-plane)

and the rigidity about it is D = sum Q_l (h_l^3 / 12 + h_l (z_l - z_n)^2) [N m], with the
Q h-weighted Poisson ratio.  The reference surface of the mesh (the outer skin surface
on the robot, the skin's mid-surface on the square sample) is offset from the neutral
surface by ``neutral_offset_m``: the membrane strain is taken on the reference surface
(the difference is the offset times the curvature change, under 1.5 mm x 1/R here).

Jamming bars (n filler layers of total thickness t, width w, modulus E(p)): along the
bar an axial stiffness E(p) t per width [N/m] and a bending rigidity per width
E(p) t^3 / 12 r(p) [N m], r = 1 / n^2 vented (the layers slide: n independent
beams of thickness t / n) and 1 jammed (they bend as one: eq. 4-5);
``materials.bar_stiffness`` holds the interpolation between the two.  A bar bends
about its own mid-plane (its bag lets it slide lengthwise on the patch: no offset
coupling); a face partly covered by a bar carries the covered fraction of both.
"""

from __future__ import annotations

import numpy as np


def youngs_poisson(mu_pa, lam_pa):
    """(E [Pa], nu) of the small-strain limit of the neo-Hookean energy."""
    mu, lam = np.asarray(mu_pa, float), np.asarray(lam_pa, float)
    return mu * (3.0 * lam + 2.0 * mu) / (lam + mu), lam / (2.0 * (lam + mu))


def laminate(thickness_m, mu_pa, lam_pa):
    """Bonded layers (bottom to top, last axis) -> (rigidity D [N m], nu, neutral_offset_m).

    thickness_m, mu_pa, lam_pa: (..., K).  neutral_offset_m: z_n above the stack's
    bottom face [m].
    """
    h = np.asarray(thickness_m, float)
    e, nu = youngs_poisson(mu_pa, lam_pa)
    q = e / (1.0 - nu * nu)
    top = np.cumsum(h, axis=-1)
    z = top - 0.5 * h
    qh = q * h
    zn = (qh * z).sum(-1) / qh.sum(-1)
    d = (q * (h**3 / 12.0 + h * (z - zn[..., None]) ** 2)).sum(-1)
    nu_eff = (qh * nu).sum(-1) / qh.sum(-1)
    return d, nu_eff, zn
