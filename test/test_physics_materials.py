"""Material fitting by eq. 2 and the jamming-bar stiffness law."""

import numpy as np
import pytest

from mannequin.physics import materials as mat


def test_fit_recovers_known_mu_from_noisy_synthetic_data():
    # eq. 2 is linear in mu: least squares on 1% noisy data of mu = 0.23 MPa must land within 1%.
    rng = np.random.default_rng(1)
    stretch = np.linspace(1.05, 2.0, 40)
    stress = mat.uniaxial_cauchy_stress(stretch, mat.SKIN_MU_PA)
    noisy = stress * (1.0 + 0.01 * rng.standard_normal(stretch.size))
    mu = mat.fit_shear_modulus(stretch, noisy)
    assert abs(mu - mat.SKIN_MU_PA) / mat.SKIN_MU_PA < 0.01
    # exact data -> exact mu (round trip)
    assert mat.fit_shear_modulus(stretch, stress) == pytest.approx(mat.SKIN_MU_PA, rel=1e-12)


@pytest.mark.parametrize(
    "stretch, stress, word",
    [
        ([1.1, 1.2], [1.0], "length"),
        ([], [], "at least one"),
        ([1.1, np.nan], [1.0, 2.0], "finite"),
        ([-1.0, 1.2], [1.0, 2.0], "positive"),
        ([1.0, 1.0], [0.0, 0.0], "identifiable"),
    ],
)
def test_fit_rejects_bad_data(stretch, stress, word):
    with pytest.raises(ValueError, match=word):
        mat.fit_shear_modulus(stretch, stress)


def test_bar_modulus_endpoints_and_monotone():
    assert mat.bar_youngs_modulus(0.0) == pytest.approx(mat.BAR_E_UNJAMMED_PA)
    assert mat.bar_youngs_modulus(-40e3) == pytest.approx(mat.BAR_E_JAMMED_PA)
    assert mat.bar_youngs_modulus(-80e3) == pytest.approx(mat.BAR_E_JAMMED_PA)
    e = mat.bar_youngs_modulus(np.linspace(0, -40e3, 9))
    assert np.all(np.diff(e) > 0)
    for bad in (1.0, -80001.0, np.nan):
        with pytest.raises(ValueError):
            mat.bar_youngs_modulus(bad)


def test_jamming_ratio_and_lame_conversions():
    assert mat.jammed_bending_ratio(15) == 225.0
    with pytest.raises(ValueError):
        mat.jammed_bending_ratio(0)
    mu, lam = mat.lame_from_youngs(7e6, 0.3)
    # E = mu (3 lam + 2 mu) / (lam + mu), nu = lam / (2 (lam + mu))
    assert mu * (3 * lam + 2 * mu) / (lam + mu) == pytest.approx(7e6)
    assert lam / (2 * (lam + mu)) == pytest.approx(0.3)
    assert mat.poisson_ratio(mat.LAMBDA_OVER_MU) == pytest.approx(mat.LAMBDA_OVER_MU / (2 * (mat.LAMBDA_OVER_MU + 1)))
