"""Body model: blending algebra (anny's rules), frame, units, population sampler."""

import numpy as np
import pytest

from mannequin.geometry import body as B


@pytest.fixture(scope="module")
def model():
    return B.BodyModel()


def test_interpolation_coefficients_hat_functions():
    # at the anchors the coefficients are the identity, in between they are linear, sum 1
    a = (0.0, 0.5, 1.0)
    c = B.interpolation_coefficients(np.array([0.0, 0.25, 0.5, 0.9, 1.0, 1.4]), a)
    np.testing.assert_allclose(c[[0, 2, 4]], np.eye(3)[[0, 1, 2]])
    np.testing.assert_allclose(c[1], [0.5, 0.5, 0.0])
    np.testing.assert_allclose(c[3], [0.0, 0.2, 0.8])
    np.testing.assert_allclose(c[5], [0.0, 0.0, 1.0])  # clamped like anny without extrapolation
    np.testing.assert_allclose(c.sum(axis=1), 1.0)


def test_macro_weights_partition_of_unity(model):
    # the universal block is a full tensor product of hat functions: its weights sum to 1
    labels = model.data.macro_labels
    rng = np.random.default_rng(3)
    params = [
        dict(gender=g, age=a, muscle=m, weight=w)
        for g, a, m, w in zip(rng.random(5), 2 / 3 + rng.random(5) / 3, rng.random(5), rng.random(5))
    ]
    w = B.macro_weights(params, labels)
    uni = np.array([lab.startswith("universal") for lab in labels])
    np.testing.assert_allclose(w[:, uni].sum(axis=1), 1.0, atol=1e-12)
    race = np.array([lab.startswith("race") for lab in labels])
    np.testing.assert_allclose(w[:, race].sum(axis=1), 1.0, atol=1e-12)
    # pure anchors select exactly one universal target
    w1 = B.macro_weights({"gender": 1.0, "age": 1.0, "muscle": 0.0, "weight": 1.0}, labels)[0]
    k = labels.index("universal-female-old-minmuscle-maxweight")
    assert w1[k] == pytest.approx(1.0) and np.sum(w1[uni]) == pytest.approx(1.0)


def test_body_frame_units_and_symmetry(model):
    mesh = model.body({})
    v = mesh.vertices
    # mannequin_base origin: centroid of the lower cut loop
    np.testing.assert_allclose(v[model.data.bottom_loop].mean(axis=0), 0.0, atol=1e-12)
    ext = v.max(axis=0) - v.min(axis=0)
    assert 0.15 < ext[0] < 0.4 and 0.4 < ext[1] < 1.0 and 0.2 < ext[2] < 0.5  # metres, upright
    assert v[:, 1].max() == pytest.approx(-v[:, 1].min(), rel=1e-3)  # MakeHuman is symmetric in y
    assert mesh.is_winding_consistent and mesh.volume > 0  # outward normals (open mesh: signed)


def test_local_targets_are_linear_on_each_side(model):
    p = {"gender": 0.0}
    x0 = model.vertices(p)
    xp = model.vertices({**p, "shoulder_dist": 1.0})
    xh = model.vertices({**p, "shoulder_dist": 0.5})
    np.testing.assert_allclose(xh - x0, 0.5 * (xp - x0), atol=1e-12)
    assert np.abs(xp - x0).max() > 0.005


def test_batch_matches_single(model):
    ps = [{"gender": 0.2, "height": 0.7}, {"gender": 0.9, "weight": 0.1, "neck_circ": -0.5}]
    xb = model.vertices(ps)
    for p, x in zip(ps, xb):
        np.testing.assert_allclose(model.vertices(p), x, rtol=0, atol=1e-12)


def test_stature_monotone_in_height(model):
    h = [model.stature_m({"gender": 0.0, "height": t}) for t in (0.0, 0.3, 0.6, 1.0)]
    assert np.all(np.diff(h) > 0)


@pytest.mark.parametrize(
    "bad, word",
    [
        ({"nonsense": 1.0}, "unknown"),
        ({"gender": float("nan")}, "finite"),
        ({"weight": 1.5}, "[0, 1]"),
        ({"age": 0.3}, "adult"),
        ({"neck_circ": 2.0}, "[-1, 1]"),
    ],
)
def test_bad_parameters(model, bad, word):
    with pytest.raises(ValueError, match=word.replace("[", r"\[").replace("]", r"\]")):
        model.body(bad)


def test_age_from_years():
    assert B.age_from_years(25.0) == pytest.approx(2 / 3)
    assert B.age_from_years(90.0) == pytest.approx(1.0)
    assert B.age_from_years(10.0) == pytest.approx(2 / 3)


def test_population_seeded_and_valid(model):
    a = B.sample_population(6, seed=7)
    b = B.sample_population(6, seed=7)
    c = B.sample_population(6, seed=8)
    assert a == b and a != c
    assert [s for s, _ in a] == ["male", "female"] * 3
    for sex, p in a:
        model.body(p)  # parameters in range
        assert p["gender"] == (0.0 if sex == "male" else 1.0)
    # the calibrated stature is linear in the height parameter: reproduced nearly exactly
    # on average (targets are drawn around the published mean)
    pop = B.sample_population(200, seed=1)
    for sex in B.SEXES:
        st = np.array([model.stature_m(p) for s, p in pop if s == sex])
        mean, sd = B.ANTHROPOMETRY[sex]["stature"]
        assert abs(st.mean() - mean) < 3 * sd / np.sqrt(len(st)) + 0.005
        assert 0.6 * sd < st.std() < 1.3 * sd


def test_population_bad_size():
    with pytest.raises(ValueError, match="positive integer"):
        B.sample_population(0)
    with pytest.raises(ValueError, match="sex"):
        B.sample_population(2, sexes=("robot",))


def test_the_stored_population_calibration_is_current():
    # population_calibration reads the stored file only when its key (model data, measure.py,
    # constants) matches; a stale file makes every process re-measure 66 bodies (~45 s)
    stored = np.load(B.CALIBRATION_PATH)
    assert str(stored["key"]) == B.calibration_key(), (
        "src/mannequin/data/population_calibration.npz is stale: run `mannequin design` or "
        "`python -c 'from mannequin.geometry.body import save_population_calibration as s; s()'`"
    )
