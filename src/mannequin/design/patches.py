"""Segmentation of the skin into patches from deformation gradients (paper II.C).

The paper groups adjacent elements whose deformation gradients are close
(``||F_i - F_j||_F^2 <= delta``) and cuts large / distinct deformations into
separate patches, ending with 27 patches.  Here the same idea is posed as a
constrained clustering of the skin's triangles:

1. features per triangle: the stretch ``S - I`` (polar decomposition ``F = RS``)
   over all target bodies, compressed by PCA, and the triangle centroid
   (weight ``POSITION_WEIGHT``) so that patches stay compact;
2. the skin's regions (neck, shoulder, chest, back, upper arm) split
   by side give the groups; each group gets a fixed number of patches
   (``PATCH_PLAN``: 3 per region and side = 24 on the two platforms, 3 on the
   neck), found by seeded k-means (``scipy.cluster.vq.kmeans2``) on the left
   side and mirrored to the right (a symmetric population, identical platforms);
3. every patch is made edge-connected: fragments are merged into the
   neighbouring patch they share most edges with.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.cluster.vq import kmeans2
from scipy.sparse.csgraph import connected_components

from mannequin.geometry.skin import interior_edges

POSITION_WEIGHT = 1.0
PCA_COMPONENTS = 8
# (region, side) -> number of patches; side +1 left (y > 0), -1 right, 0 both
PATCH_PLAN = {
    ("neck", 0): 3,
    ("shoulder", 1): 3,
    ("chest", 1): 3,
    ("back", 1): 3,
    ("upper_arm", 1): 3,
    ("shoulder", -1): 3,
    ("chest", -1): 3,
    ("back", -1): 3,
    ("upper_arm", -1): 3,
}
N_PATCHES = sum(PATCH_PLAN.values())


def face_adjacency(faces: np.ndarray) -> np.ndarray:
    """(e, 2) pairs of faces sharing an edge."""
    return interior_edges(faces)[1]


def stretch_features(S: np.ndarray, n_components: int = PCA_COMPONENTS) -> np.ndarray:
    """(m, c) PCA scores of the per-face stretches ``S - I`` over targets; ``S``: (k, m, 3, 3).

    The six independent components of each symmetric ``S - I`` for every target
    are stacked per face and reduced by PCA (SVD of the centred matrix); scores
    are scaled so the features have unit total variance.
    """
    k, m = S.shape[:2]
    iu = np.triu_indices(3)
    X = (S - np.eye(3))[..., iu[0], iu[1]]  # (k, m, 6)
    X = np.moveaxis(X, 0, 1).reshape(m, k * 6)
    X = X - X.mean(axis=0)
    U, s, _ = np.linalg.svd(X, full_matrices=False)
    c = min(n_components, len(s))
    scores = U[:, :c] * s[:c]
    total = np.sqrt((scores**2).sum(axis=1).mean())
    return scores / total if total > 0 else scores


def make_connected(labels: np.ndarray, adjacency: np.ndarray, max_rounds: int = 20) -> np.ndarray:
    """Merge every fragment of a label (not its largest component) into its most-adjacent label."""
    lab = labels.copy()
    m = len(lab)
    for _ in range(max_rounds):
        changed = False
        same = lab[adjacency[:, 0]] == lab[adjacency[:, 1]]
        a = adjacency[same]
        g = sp.coo_matrix((np.ones(len(a)), (a[:, 0], a[:, 1])), shape=(m, m))
        ncomp, comp = connected_components(g, directed=False)
        sizes = np.bincount(comp, minlength=ncomp)
        for L in np.unique(lab):
            comps = np.unique(comp[lab == L])
            if len(comps) <= 1:
                continue
            keep = comps[np.argmax(sizes[comps])]
            for c in comps:
                if c == keep:
                    continue
                members = np.flatnonzero(comp == c)
                mask = np.zeros(m, bool)
                mask[members] = True
                cross = adjacency[mask[adjacency[:, 0]] ^ mask[adjacency[:, 1]]]
                other = np.where(mask[cross[:, 0]], lab[cross[:, 1]], lab[cross[:, 0]])
                other = other[other != L]
                if len(other):
                    lab[members] = np.bincount(other).argmax()
                    changed = True
        if not changed:
            break
    return lab


MIN_PATCH_FRACTION = 0.35
"""Each patch of a group gets at least this fraction of the group's mean patch size
(tiny patches vanish in the 6 mm gaps and cannot carry an actuator and two bars)."""


def cluster_group(features: np.ndarray, k: int, seed: int = 0, restarts: int = 12) -> np.ndarray:
    """Seeded k-means labels (0..k-1) of feature rows: k-means++ init, the lowest-cost of
    ``restarts`` runs whose clusters all hold >= MIN_PATCH_FRACTION of the mean size."""
    if len(features) < k:
        raise ValueError(f"cannot split {len(features)} faces into {k} patches")
    best, best_cost = None, np.inf
    min_size = MIN_PATCH_FRACTION * len(features) / k
    for r in range(restarts):
        centroids, lab = kmeans2(features, k, minit="++", seed=np.random.default_rng(seed + r))
        cost = ((features - centroids[lab]) ** 2).sum()
        sizes = np.bincount(lab, minlength=k)
        if sizes.min() >= min_size and cost < best_cost:
            best, best_cost = lab, cost
    if best is None:
        raise ValueError(f"k-means found no split into {k} patches of >= {min_size:.0f} faces")
    return best


def mirror_labels(labels: np.ndarray, face_centres: np.ndarray, y_mid: float = 0.0) -> np.ndarray:
    """Make a segmentation exactly left/right symmetric: every face with ``y < y_mid`` takes the
    twin of the label of its mirror face (``y -> 2 y_mid - y``); a label's twin is the label its
    faces' mirrors carry most.  Fragment merging (``make_connected``) decides each side on its
    own and breaks the symmetry on a few faces, which changes a patch's mean push direction."""
    from scipy.spatial import cKDTree

    mirrored = face_centres * np.array([1.0, -1.0, 1.0]) + np.array([0.0, 2 * y_mid, 0.0])
    _, j = cKDTree(face_centres).query(mirrored)
    n = labels.max() + 1
    votes = np.zeros((n, n), np.int64)
    np.add.at(votes, (labels, labels[j]), 1)
    twin = votes.argmax(axis=1)
    out = labels.copy()
    right = face_centres[:, 1] < y_mid - 1e-9
    out[right] = twin[labels[j[right]]]
    return out


def segment(
    face_centres: np.ndarray,
    face_region: np.ndarray,
    region_names,
    faces: np.ndarray,
    S: np.ndarray,
    seed: int = 0,
    plan: dict = PATCH_PLAN,
    position_weight: float = POSITION_WEIGHT,
) -> np.ndarray:
    """(m,) patch index per face, 0..N-1, numbered by the plan's order (see module docstring).

    ``face_region``: region index per face; ``S``: (k, m, 3, 3) stretches over targets.
    """
    feat = stretch_features(S)
    pos = face_centres - face_centres.mean(axis=0)
    pos = pos / np.sqrt((pos**2).sum(axis=1).mean())
    side = np.sign(face_centres[:, 1] - face_centres[:, 1].mean())
    labels = -np.ones(len(face_centres), dtype=np.int64)
    offset = 0
    done = {}
    y_mid = face_centres[:, 1].mean()
    for (region, s), k in plan.items():
        r = list(region_names).index(region)
        sel = (face_region == r) & ((side == s) | (s == 0))
        idx = np.flatnonzero(sel)
        if len(idx) == 0:
            raise ValueError(f"no faces in region {region!r} side {s}")
        twin = done.get((region, -s))
        if s != 0 and twin is not None and twin[2] == k:
            # mirror the twin group's patches (the population is left/right symmetric, and
            # two identical platforms are what one builds)
            from scipy.spatial import cKDTree

            t_idx, t_off, _ = twin
            mirrored = face_centres[idx] * np.array([1.0, -1.0, 1.0]) + np.array([0.0, 2 * y_mid, 0.0])
            _, j = cKDTree(face_centres[t_idx]).query(mirrored)
            labels[idx] = labels[t_idx][j] - t_off + offset
        else:
            f = np.hstack([feat[idx], position_weight * pos[idx] * np.sqrt(feat.shape[1] / 3.0)])
            labels[idx] = offset + cluster_group(f, k, seed=seed + offset)
        done[(region, s)] = (idx, offset, k)
        offset += k
    if np.any(labels < 0):
        # faces on the mid-sagittal line outside the neck: nearest labelled face
        from scipy.spatial import cKDTree

        miss = labels < 0
        _, j = cKDTree(face_centres[~miss]).query(face_centres[miss])
        labels[miss] = labels[~miss][j]
    labels = mirror_labels(make_connected(labels, face_adjacency(faces)), face_centres, y_mid)
    # make_connected may swallow a whole fragment-only label: renumber densely in plan order
    uniq = np.unique(labels)
    if len(uniq) != offset:
        raise ValueError(f"segmentation lost patches: {len(uniq)} of {offset}")
    return labels
