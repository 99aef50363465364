"""Coverage fractions: exact on synthetic measurements, consistent on sampled bodies."""

import numpy as np
import pytest

from mannequin.planning.coverage import DIMENSIONS, Coverage, coverage, dimension_coverage
from mannequin.planning.targets import TABLE_I_RANGES


def test_dimension_coverage_counts_inside_the_ranges():
    lo, hi = TABLE_I_RANGES["shoulder_width"]
    # 10 bodies evenly over [lo - 10 cm, hi + 10 cm] in 1/9 steps: which fall inside is known
    v = np.linspace(lo - 0.1, hi + 0.1, 10)
    meas = {"shoulder_width": v, "neck_circumference": np.full(10, 0.36)}
    meas["neck_circumference"][3] = np.nan  # a failed measurement is not covered
    cov = dimension_coverage(["male"] * 5 + ["female"] * 5, meas, TABLE_I_RANGES)
    inside = (v >= lo) & (v <= hi)
    np.testing.assert_array_equal(cov["shoulder_width"], inside)
    assert cov["neck_circumference"].sum() == 9
    np.testing.assert_array_equal(cov["all"], inside & (np.arange(10) != 3))
    c = Coverage(["male"] * 5 + ["female"] * 5, meas, TABLE_I_RANGES, cov)
    assert c.fraction("shoulder_width", "male") == pytest.approx(inside[:5].mean())
    assert c.fraction("shoulder_width", "female") == pytest.approx(inside[5:].mean())


def test_population_coverage_is_consistent():
    cov = coverage(3, seed=1)
    assert len(cov.sexes) == 6 and set(cov.sexes) == {"male", "female"}
    assert set(cov.covered) == set(DIMENSIONS) | {"all"}
    for k in DIMENSIONS:
        v = cov.measurements[k]
        lo, hi = cov.ranges[k]
        np.testing.assert_array_equal(cov.covered[k], np.isfinite(v) & (v >= lo) & (v <= hi))
    for sex in ("male", "female"):
        assert cov.fraction("all", sex) <= min(cov.fraction(k, sex) for k in DIMENSIONS)
        mean, sd = cov.stats("shoulder_width", sex)
        assert 0.3 < mean < 0.5 and 0 < sd < 0.1  # shoulder widths of adults, in metres
    d = cov.to_dict()
    assert d["bodies"] == {"male": 3, "female": 3} and d["coverage"]["shoulder_width"]["paper"] == [0.5, 0.7]


def test_population_size_is_checked():
    with pytest.raises(ValueError, match="bodies per sex"):
        coverage(0)


def test_the_skin_carries_the_body_with_it():
    # skin_on_body: the average body follows the skin (same triangle, same barycentrics) and
    # keeps its offset: a still skin leaves it where it is, a moved skin moves it alike
    from mannequin.planning.coverage import skin_on_body

    rng = np.random.default_rng(0)
    skin = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.1, 0.1, 0.0]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    body = np.c_[rng.uniform(0.0, 0.1, (20, 2)), rng.uniform(-0.002, 0.002, 20)]
    np.testing.assert_allclose(skin_on_body(skin, skin, faces, body), body, atol=1e-7)
    np.testing.assert_allclose(
        skin_on_body(skin, skin + [0.0, 0.0, 0.01], faces, body), body + [0.0, 0.0, 0.01], atol=1e-7
    )
    bent = skin.copy()
    bent[3, 2] = 0.02  # one corner raised: points on the far triangle rise by its barycentric weight
    moved = skin_on_body(skin, bent, faces, body)
    assert np.all(moved[:, 2] - body[:, 2] >= -1e-7) and np.max(moved[:, 2] - body[:, 2]) > 0.005


def test_range_samples_cover_the_joint_box():
    from mannequin.planning.coverage import range_samples

    lo, hi = np.zeros(4), np.array([0.02, 0.02, 0.069, 0.069])
    s = dict(range_samples(lo, hi, {"neck": [0], "platforms": [2, 3]}, np.full(4, 0.001), corners=3, seed=1))
    assert list(s)[:5] == ["rest", "lower", "upper", "neck up", "platforms up"] and len(s) == 8
    np.testing.assert_array_equal(s["platforms up"], [0.0, 0.0, 0.069, 0.069])
    assert all(np.all((q == lo) | (q == hi)) for k, q in s.items() if k.startswith("corner"))
