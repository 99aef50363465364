"""Clustering of a synthetic deformation field with planted regions; connectivity repair."""

import numpy as np
import pytest

from mannequin.design import patches as PT


def grid_mesh(nx=30, ny=20, h=0.01):
    ys, zs = np.meshgrid(np.arange(nx) * h, np.arange(ny) * h, indexing="ij")
    v = np.stack([np.zeros(nx * ny), ys.ravel(), zs.ravel()], axis=1)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return v, f


def test_clustering_recovers_planted_regions():
    v, f = grid_mesh()
    c = v[f].mean(axis=1)
    # three planted vertical bands with distinct stretch behaviour over 12 targets
    planted = np.digitize(c[:, 1], [0.10, 0.20])
    rng = np.random.default_rng(0)
    k = 12
    stretch = rng.normal(size=(3, k, 3)) * 0.1  # per band, per target: diag stretch
    S = np.zeros((k, len(f), 3, 3))
    for band in range(3):
        for t in range(k):
            S[t, planted == band] = np.diag(1.0 + stretch[band, t])
    S += 0.003 * rng.normal(size=S.shape)  # measurement noise
    S = 0.5 * (S + np.swapaxes(S, -1, -2))
    feat = PT.stretch_features(S)
    labels = PT.cluster_group(feat, 3, seed=1)
    # the recovered partition equals the planted one up to renaming
    table = np.zeros((3, 3), int)
    np.add.at(table, (planted, labels), 1)
    assert np.all((table > 0).sum(axis=1) == 1) and np.all((table > 0).sum(axis=0) == 1)


def test_segment_with_regions_plan_and_connectivity():
    v, f = grid_mesh()
    c = v[f].mean(axis=1)
    region_names = ("left_part", "right_part")
    region = (c[:, 1] < 0.145).astype(int)  # 0 = y >= 0.145 ("left"), 1 = right
    # planted: two stretch behaviours per side split along z
    rng = np.random.default_rng(2)
    S = np.broadcast_to(np.eye(3), (8, len(f), 3, 3)).copy()
    for t in range(8):
        S[t, c[:, 2] > 0.1] += np.diag(rng.normal(size=3) * 0.1)
    plan = {("left_part", 1): 2, ("right_part", -1): 2}
    lab = PT.segment(c, region, region_names, f, S, seed=0, plan=plan, position_weight=0.3)
    assert sorted(np.unique(lab)) == [0, 1, 2, 3]
    assert set(lab[c[:, 1] > 0.16]) <= {0, 1} and set(lab[c[:, 1] < 0.13]) <= {2, 3}
    # every patch is one edge-connected piece
    adj = PT.face_adjacency(f)
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    for p in range(4):
        sel = np.flatnonzero(lab == p)
        m = np.zeros(len(f), bool)
        m[sel] = True
        a = adj[m[adj[:, 0]] & m[adj[:, 1]]]
        g = sp.coo_matrix((np.ones(len(a)), (a[:, 0], a[:, 1])), shape=(len(f), len(f)))
        _, comp = connected_components(g, directed=False)
        assert len(np.unique(comp[sel])) == 1


def test_make_connected_merges_fragments():
    v, f = grid_mesh(10, 10)
    lab = np.zeros(len(f), int)
    lab[f[:, 0] == 0] = 1  # one face of label 1 at a corner ...
    lab[f[:, 0] == 55] = 1  # ... and a detached fragment in the middle
    out = PT.make_connected(lab, PT.face_adjacency(f))
    assert (out == 1).sum() == (f[:, 0] == 0).sum() or (out == 1).sum() == (f[:, 0] == 55).sum()


def test_too_few_faces():
    with pytest.raises(ValueError, match="cannot split"):
        PT.cluster_group(np.zeros((2, 3)), 3)
