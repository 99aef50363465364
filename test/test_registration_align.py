"""Registration: known rigid misalignments, partial scans, the plain-ICP failure it fixes."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mannequin.registration import (
    RegistrationConfig,
    evaluate,
    plain_icp,
    pose_error,
    prepare_target,
    register,
    rigid_transform,
    transform_points,
)
from mannequin.registration.synthetic import shoulder_like_mesh
from mannequin.simulation.scanner import ScannerConfig, simulate_scan

DEG = np.pi / 180.0
# The acceptance bounds: 0.1 deg and 0.1 mm.
ANGLE_TOL = 0.1 * DEG
TRANS_TOL_M = 1e-4


@pytest.fixture(scope="module")
def body():
    v, f, region = shoulder_like_mesh(30)
    return v, f, region


@pytest.fixture(scope="module")
def target(body):
    v, f, _ = body
    return prepare_target(v, f)


@pytest.fixture(scope="module")
def skin_scan(body):
    """A noisy (0.1 mm), holed, visibility-limited scan in the skin frame (identity pose)."""
    v, f, _ = body
    return simulate_scan(v, f, ScannerConfig(spacing_m=0.003, seed=3), random_pose_on=False).points


def _misalign(points, axis, angle_rad, translation_m, centre):
    """Rotate the scan by ``angle_rad`` about ``axis`` through ``centre`` and translate.

    Returns the moved points and the true scan -> target transform (the inverse move).
    """
    R = Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * angle_rad).as_matrix()
    move = rigid_transform(R, centre - R @ centre + np.asarray(translation_m))
    return transform_points(move, points), np.linalg.inv(move)


LARGE = [((1, 0, 0), 90.0), ((0, 1, 1), 180.0), ((1, -2, 3), 180.0), ((0, 0, 1), 120.0), ((1, 1, 1), 150.0)]


@pytest.mark.parametrize("axis, angle_deg", [((0, 0, 1), 30.0), *LARGE])
def test_recovers_known_misalignment(body, target, skin_scan, axis, angle_deg):
    v, f, _ = body
    centre = v.mean(axis=0)
    moved, truth = _misalign(skin_scan, axis, angle_deg * DEG, (0.05, -0.03, 0.02), centre)
    ours = register(moved, target=target)
    angle, trans = pose_error(ours.transform, truth, centre)
    assert angle < ANGLE_TOL and trans < TRANS_TOL_M, (angle / DEG, trans)
    assert ours.trusted and ours.fitness > 0.95


def test_plain_icp_fails_from_large_rotations(body, target, skin_scan):
    """Same scans, same target samples: plain point-to-plane ICP from identity lands in a
    local minimum (e.g. the body turned back to front) for most rotations >= 90 deg,
    and the trust check flags most of those failures."""
    v, f, _ = body
    centre = v.mean(axis=0)
    errors, flagged = [], []
    for axis, angle_deg in LARGE:
        moved, truth = _misalign(skin_scan, axis, angle_deg * DEG, (0.05, -0.03, 0.02), centre)
        plain = plain_icp(moved, v, f, target=target, iterations=30)
        errors.append(pose_error(plain.transform, truth, centre)[0])
        flagged.append(not plain.trusted)
    failed = np.array(errors) > 5.0 * DEG
    assert failed.sum() >= 4, np.degrees(errors)
    assert np.all(np.array(flagged)[failed]), "a plain-ICP local minimum was reported as trusted"


def test_plain_icp_succeeds_from_a_small_misalignment(body, target, skin_scan):
    """The baseline is a fair one: from 3 deg / 5 mm it converges too."""
    v, f, _ = body
    centre = v.mean(axis=0)
    moved, truth = _misalign(skin_scan, (0, 1, 0), 3.0 * DEG, (0.005, 0, 0), centre)
    plain = plain_icp(moved, v, f, target=target)
    angle, trans = pose_error(plain.transform, truth, centre)
    assert angle < 0.2 * DEG and trans < 3e-4


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_half_scans_are_aligned(body, target, skin_scan, seed):
    """50% partial scans: everything on one side of a random plane through the centroid is cut."""
    v, f, _ = body
    rng = np.random.default_rng(seed)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    s = (skin_scan - skin_scan.mean(axis=0)) @ d
    half = skin_scan[s <= np.median(s)]
    moved, truth = _misalign(half, rng.normal(size=3), rng.uniform(60, 180) * DEG, rng.normal(0, 0.1, 3), v.mean(0))
    res = register(moved, target=target)
    angle, trans = pose_error(res.transform, truth, v.mean(axis=0))
    assert angle < ANGLE_TOL and trans < TRANS_TOL_M, (angle / DEG, trans)
    assert res.trusted


def test_random_poses_from_the_simulated_scanner(body, target):
    """Full pipeline: scanner with random SO(3) pose, evaluate() recovers the inverse pose."""
    v, f, region = body
    for seed in (11,):
        scan = simulate_scan(v, f, ScannerConfig(spacing_m=0.003, seed=seed))
        ev = evaluate(scan.points, target=target, target_region=region)
        angle, trans = pose_error(ev.transform, np.linalg.inv(scan.pose), v.mean(axis=0))
        assert angle < ANGLE_TOL and trans < TRANS_TOL_M
        # Same shape: the remaining error is the 0.1 mm range noise (p95 of |N(0, s)| = 1.96 s).
        assert ev.metrics.scan_to_target.p95_m == pytest.approx(1.96e-4, rel=0.15)
        assert set(ev.metrics.regions) >= {"all", "neck", "shoulder", "chest", "back", "upper_arm"}


def test_skip_global_refines_only_locally(body, target, skin_scan):
    v, f, _ = body
    centre = v.mean(axis=0)
    near, truth = _misalign(skin_scan, (1, 0, 0), 2.0 * DEG, (0.003, 0, 0), centre)
    res = register(near, target=target, skip_global=True)
    angle, trans = pose_error(res.transform, truth, centre)
    assert angle < ANGLE_TOL and trans < TRANS_TOL_M and res.method == "icp"
    far, truth = _misalign(skin_scan, (1, 0, 0), 170.0 * DEG, (0, 0, 0), centre)
    res = register(far, target=target, skip_global=True)
    assert pose_error(res.transform, truth, centre)[0] > 5.0 * DEG
    assert not res.trusted


def test_a_different_shape_is_not_trusted(target):
    """A scan of a sphere cannot fit the shoulder: fitness or RMSE must say so."""
    rng = np.random.default_rng(0)
    u = rng.normal(size=(5000, 3))
    sphere = 0.15 * u / np.linalg.norm(u, axis=1, keepdims=True)
    light = RegistrationConfig(global_restarts=1, ransac_max_iterations=20000, icp_iterations=15)
    res = register(sphere, target=target, config=light)
    assert not res.trusted


def test_trust_thresholds_come_from_config(body, target, skin_scan):
    v, f, _ = body
    strict = RegistrationConfig(trust_max_inlier_rmse_m=1e-6)  # tighter than the 0.1 mm noise
    res = register(skin_scan, target=prepare_target(v, f, strict), config=strict)
    assert res.fitness > 0.95 and not res.trusted


def test_pose_error_of_a_known_rotation():
    R = Rotation.from_rotvec([0, 0, 0.3]).as_matrix()
    a, t = pose_error(rigid_transform(R, [0.0, 0.0, 0.0]), np.eye(4), centre_m=[1.0, 0.0, 0.0])
    assert a == pytest.approx(0.3, abs=1e-12)
    assert t == pytest.approx(2 * np.sin(0.15), abs=1e-12)  # chord of a unit circle


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"voxel_m": -1.0}, "voxel_m"),
        ({"trust_min_fitness": 1.5}, "trust_min_fitness"),
        ({"robust_kernel": "cauchy2"}, "robust_kernel"),
        ({"icp_scales": ()}, "icp_scales"),
        ({"global_restarts": 0}, "global_restarts"),
    ],
)
def test_bad_config_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RegistrationConfig(**kwargs)


def test_config_from_dict_rejects_unknown_keys():
    assert RegistrationConfig.from_dict({"voxel_m": 0.01, "icp_scales": [2, 1]}).icp_scales == (2.0, 1.0)
    with pytest.raises(ValueError, match="unknown registration parameter"):
        RegistrationConfig.from_dict({"voxel": 0.01})


def test_bad_initial_transform_is_refused(target, skin_scan):
    with pytest.raises(ValueError, match="4x4"):
        register(skin_scan, target=target, init=np.eye(3))
    with pytest.raises(ValueError, match="rigid"):
        register(skin_scan, target=target, init=np.diag([2.0, 1.0, 1.0, 1.0]))


def test_too_small_scan_is_refused(target):
    """Refused before the target is resampled for it (the automatic voxel), and at a given
    voxel, after downsampling."""
    tiny = np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0]])
    with pytest.raises(ValueError, match="too small or too sparse"):
        register(tiny, target=target)
    # 4 points, two of them in one voxel of the target's: 3 voxels
    sparse = np.array([[0.0, 0.0, 0.0], [1e-5, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.2, 0.0]])
    with pytest.raises(ValueError, match=r"only 3 voxel\(s\)"):
        register(sparse, target=target, config=RegistrationConfig(voxel_m=target.voxel_m))


def test_transform_points_is_the_rigid_motion():
    rng = np.random.default_rng(5)
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.normal(size=3)
    p = rng.normal(size=(100, 3))
    q = transform_points(rigid_transform(R, t), p)
    assert np.allclose(q, p @ R.T + t, atol=1e-14)
    # Distances are preserved by a rigid motion.
    assert np.allclose(np.linalg.norm(q[1:] - q[0], axis=1), np.linalg.norm(p[1:] - p[0], axis=1), atol=1e-12)


def test_scan_of_a_part_of_a_much_larger_target(body, skin_scan):
    """A shoulder scan against shoulder + a 0.8 m "lower body": the automatic voxel follows
    the scan (the target's diagonal / 45 would be 3 cm, coarser than the shoulder's detail)."""
    import trimesh

    v, f, _ = body
    lower = trimesh.creation.capsule(height=0.6, radius=0.1, count=[16, 16])
    V = np.concatenate([v, np.asarray(lower.vertices) + [0.0, 0.0, -0.6]])
    F = np.concatenate([f, np.asarray(lower.faces) + len(v)])
    big = prepare_target(V, F)
    moved, truth = _misalign(skin_scan, (0, 1, 1), 150.0 * DEG, (0.1, 0, 0), v.mean(axis=0))
    res = register(moved, target=big)
    angle, trans = pose_error(res.transform, truth, v.mean(axis=0))
    assert res.voxel_m < 0.6 * big.voxel_m
    assert angle < ANGLE_TOL and trans < TRANS_TOL_M and res.trusted


def test_ransac_warnings_stay_off_stdout(capfd):
    # a sparse, outlier-heavy scan: open3d's mutual filter keeps ~1 correspondence and warns
    # on (C-level) stdout, the CLI's JSON channel; register must keep it quiet
    import trimesh

    sphere = trimesh.creation.icosphere(4, radius=0.15)
    rng = np.random.default_rng(0)
    pts = sphere.sample(300, seed=1)
    pts = pts[pts[:, 2] > 0.05]
    pts = np.vstack([pts + rng.normal(0, 0.002, pts.shape), rng.uniform(-0.3, 0.3, (200, 3))])
    register(pts, np.asarray(sphere.vertices), np.asarray(sphere.faces), RegistrationConfig(seed=0), check=False)
    out, _ = capfd.readouterr()
    assert "Open3D WARNING" not in out
