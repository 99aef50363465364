"""Material constants of the three layers and the fits that produce them.

All moduli in pascals.  Facts from the paper (DESIGN.md §5):

* skin, Dragon Skin 30, incompressible neo-Hookean, shear modulus mu = 0.23 MPa;
* patches, 65A silicone, mu = 0.41 MPa;
* jamming bars, linear elastic, E = 7 MPa unjammed and E = 4 GPa jammed;
  layer-jamming theory (eq. 4-5): I_jammed / I_unjammed = n**2 for n layers.

Near-incompressibility is modelled by the compressible energy of eq. 1 with a
finite Lamé lambda = ``LAMBDA_OVER_MU * mu``.  Linear tetrahedra lock (the
discrete volume constraint is over-determined) when lambda/mu grows, so we
deliberately keep a moderate ratio (Poisson ratio ~0.476); no F-bar / mixed
formulation.  The sheet scenes mesh each layer with two elements through its
thickness; on the robot's skin one skin layer gives the same answer as two (to
0.2 mm in Hausdorff distance to the reference, ``skin_scene``) and is the standard
there, while lowering lambda/mu from 20 to 1 changes the coarse skin's error by
0.5 mm: what remains is not volumetric locking.
The bars are modelled with the same neo-Hookean energy at small strain, which
is linear elastic with Young's modulus E (mu = E / (2 (1 + nu)), nu = 0.3).
"""

from __future__ import annotations

import numpy as np

SKIN_MU_PA = 0.23e6
PATCH_MU_PA = 0.41e6
BAR_E_UNJAMMED_PA = 7.0e6
BAR_E_JAMMED_PA = 4.0e9
BAR_POISSON = 0.3
#: lambda / mu for the silicone layers (nu = r / (2 (r + 1)) = 0.476).
LAMBDA_OVER_MU = 20.0
#: Number of filler layers in a jamming bar (paper: 15).
BAR_LAYERS = 15
#: Gauge pressure at and below which a bar is taken as fully jammed [Pa].
#: The paper validates the bars at -40 kPa with E = 4 GPa; between 0 and this
#: value the modulus is interpolated geometrically (assumption, named here).
FULL_JAM_PRESSURE_PA = -40e3
MIN_PRESSURE_PA = -80e3


def lame_lambda(mu_pa, ratio=LAMBDA_OVER_MU):
    """Lamé lambda [Pa] = ratio * mu for the near-incompressible silicones."""
    return np.asarray(mu_pa, dtype=float) * float(ratio)


def poisson_ratio(ratio=LAMBDA_OVER_MU):
    """Small-strain Poisson ratio nu = lambda / (2 (lambda + mu)) for lambda = ratio mu."""
    return ratio / (2.0 * (ratio + 1.0))


def lame_from_youngs(e_pa, nu=BAR_POISSON):
    """(mu, lambda) [Pa] of a linear elastic material with Young's modulus E, Poisson nu."""
    e_pa = np.asarray(e_pa, dtype=float)
    mu = e_pa / (2.0 * (1.0 + nu))
    lam = e_pa * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    return mu, lam


def jammed_bending_ratio(n_layers=BAR_LAYERS):
    """I_jammed / I_unjammed = (w (n t)^3 / 12) / (n w t^3 / 12) = n^2 (eq. 4-5)."""
    if n_layers < 1:
        raise ValueError(f"n_layers must be >= 1, got {n_layers}")
    return float(n_layers) ** 2


def bar_youngs_modulus(pressure_pa):
    """Young's modulus [Pa] of a jamming bar at gauge pressure ``pressure_pa`` [Pa].

    0 Pa (vented) gives 7 MPa, FULL_JAM_PRESSURE_PA and below give 4 GPa; in
    between log E is linear in the pressure (stiffness rises monotonically with
    vacuum, cf. the 94x rise at -80 kPa in 2 s reported by the paper).
    Pressures must lie in [-80000, 0] Pa.
    """
    p = np.asarray(pressure_pa, dtype=float)
    if not np.all(np.isfinite(p)):
        raise ValueError("bar pressure must be finite")
    if np.any(p > 0.0) or np.any(p < MIN_PRESSURE_PA):
        raise ValueError(f"bar pressure must lie in [{MIN_PRESSURE_PA:.0f}, 0] Pa, got {p}")
    s = np.clip(p / FULL_JAM_PRESSURE_PA, 0.0, 1.0)
    return np.exp((1.0 - s) * np.log(BAR_E_UNJAMMED_PA) + s * np.log(BAR_E_JAMMED_PA))


def uniaxial_cauchy_stress(stretch, mu_pa):
    """Incompressible neo-Hookean uniaxial Cauchy stress sigma = mu (l^2 - 1/l) [Pa] (eq. 2)."""
    l = np.asarray(stretch, dtype=float)
    return mu_pa * (l * l - 1.0 / l)


def fit_shear_modulus(stretch, stress_pa):
    """Least-squares shear modulus mu [Pa] from uniaxial data by eq. 2.

    sigma_k = mu g_k with g_k = l_k^2 - 1/l_k is linear in mu, so the
    least-squares estimate is mu = sum(g sigma) / sum(g^2).  ``stretch`` is
    l = 1 + strain (dimensionless, > 0); ``stress_pa`` the Cauchy stress [Pa].
    """
    l = np.asarray(stretch, dtype=float).ravel()
    s = np.asarray(stress_pa, dtype=float).ravel()
    if l.shape != s.shape:
        raise ValueError(f"stretch and stress_pa differ in length: {l.size} vs {s.size}")
    if l.size == 0:
        raise ValueError("need at least one data point")
    if not (np.all(np.isfinite(l)) and np.all(np.isfinite(s))):
        raise ValueError("stretch and stress_pa must be finite")
    if np.any(l <= 0.0):
        raise ValueError("stretch must be positive (stretch = 1 + strain)")
    g = l * l - 1.0 / l
    gg = float(g @ g)
    if gg == 0.0:
        raise ValueError("all stretches equal 1: mu is not identifiable")
    return float(g @ s) / gg


def bar_stiffness(pressure_pa, thickness_m, n_layers=BAR_LAYERS):
    """(axial stiffness per width E t [N/m], bending rigidity per width E t^3 / 12 r [N m])
    of a jamming bar of total thickness ``thickness_m`` at gauge pressure ``pressure_pa``.

    E from ``bar_youngs_modulus``; r, the share of the solid stack's second moment that
    the bar bends with, is 1 / n^2 vented (n layers slide on each other) and 1 jammed
    (eq. 4-5), and in between log r is linear in the same jamming fraction
    s = clip(p / FULL_JAM_PRESSURE_PA, 0, 1) as log E (a monotone rise with vacuum, the
    trend of the paper's Fig. 7c; an assumption named here).
    """
    p = np.asarray(pressure_pa, dtype=float)
    e = bar_youngs_modulus(p)
    s = np.clip(p / FULL_JAM_PRESSURE_PA, 0.0, 1.0)
    r = np.exp(-(1.0 - s) * np.log(jammed_bending_ratio(n_layers)))
    t = float(thickness_m)
    return e * t, e * t**3 / 12.0 * r
