"""Design figures (PNG): patch layout (cf. paper Fig. 4b), actuator directions,
population measurements against the imitable ranges of Table I."""

from __future__ import annotations

import pathlib

import numpy as np

from mannequin.plotting import pyplot, save

TABLE_I_MM = {  # imitable ranges of the paper's prototype (Table I)
    "neck_circumference": (310, 420),
    "chest_circumference": (810, 1040),
    "shoulder_width": (320, 460),
    "shoulder_thickness": (190, 230),
    "arm_circumference": (285, 350),
    "shoulder_slope": (0, 35),  # degrees
}


def patch_layout(design, path):
    """Front and back views of the rest skin (the coarse skin mesh, with its explicit gap
    strips in grey), faces coloured by patch, labels at centroids (like the paper's Fig. 4b).
    Call after ``write_design``: the skin reads the patch data it wrote."""
    from mannequin.geometry.skin import build_skin

    plt = pyplot()
    skin = build_skin("coarse")
    v, f, lab = skin.vertices, skin.faces, skin.face_patch
    cmap = plt.get_cmap("tab20b", 27).copy()
    cmap.set_under("0.85")
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    for ax, front in zip(axes, (True, False)):
        c = v[f].mean(axis=1)
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        vis = n[:, 0] > 0 if front else n[:, 0] < 0
        yy = v[:, 1] if front else -v[:, 1]
        ax.tripcolor(
            yy,
            v[:, 2],
            f[vis],
            facecolors=lab[vis].astype(float),
            cmap=cmap,
            vmin=-0.5,
            vmax=26.5,
            edgecolors="k",
            linewidth=0.05,
        )
        for p in range(len(design.centroid)):
            sel = (lab == p) & vis
            if sel.sum() > 5:
                cc = c[sel].mean(axis=0)
                ax.text(cc[1] if front else -cc[1], cc[2], str(p + 1), ha="center", va="center", fontsize=7)
        ax.set_aspect("equal")
        ax.set_title("front (viewer's left = robot's right)" if front else "back")
        ax.set_xlabel("y (m)" if front else "-y (m)")
        ax.set_ylabel("z (m)")
    fig.suptitle("27 patches on the rest skin, 6 mm gap strips in grey (coarse skin mesh)")
    save(fig, path, dpi=120)


def _box_edges(centre, axes, half) -> np.ndarray:
    """(12, 2, 3) edges of an oriented box (axes as columns)."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if np.sum(corners[a] != corners[b]) == 1]
    pts = centre + (corners * half) @ axes.T
    return np.array([[pts[a], pts[b]] for a, b in pairs])


def actuator_directions(design, path):
    """Actuator rod ends, push directions t_bar and housings (design.placement; dashed: not
    buildable), front and side views, coloured by platform."""
    from mannequin.design.placement import actuator_boxes

    plt = pyplot()
    colours = {"platform_left": "tab:blue", "platform_right": "tab:red", "neck": "tab:green"}
    v = design.avg_vertices
    pl = design.placement
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    for ax, (i, j, name) in zip(axes, ((1, 2, "front: y-z"), (0, 2, "side: x-z"))):
        ax.scatter(v[:, i], v[:, j], s=0.3, c="0.75")
        for p in range(len(design.centroid)):
            c, t = (pl.rod_end[p] if pl is not None else design.centroid[p]), design.direction[p]
            col = colours[design.patch_platform[p]]
            ax.quiver(c[i], c[j], t[i], t[j], color=col, angles="xy", scale_units="xy", scale=12, width=0.004)
            ax.text(c[i], c[j], str(p + 1), fontsize=6)
            if pl is not None:
                bc, bA, bh = actuator_boxes(pl.rod_end[p], pl.frame[p], design.rest_stroke[p])
                for e in _box_edges(bc[0], bA[0], bh[0]):
                    ax.plot(e[:, i], e[:, j], color=col, lw=0.5, ls="-" if pl.buildable[p] else "--")
        ax.set_aspect("equal")
        ax.set_title(name)
    for k, col in colours.items():
        axes[0].plot([], [], color=col, label=k)
    axes[0].plot([], [], color="k", ls="--", lw=0.5, label="housing not buildable")
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle("actuator push directions (eq. 10) at the rod ends, and the 40 x 20 x 10 mm housings")
    save(fig, path, dpi=120)


def measurement_histograms(design, path):
    """Histograms of the population's measurements by sex, with Table I ranges and the rest skin."""
    plt = pyplot()
    ok = [(s, m) for s, m in zip(design.sexes, design.target_measurements) if m]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    for ax, (key, (lo, hi)) in zip(axes.ravel(), TABLE_I_MM.items()):
        scale = np.degrees(1.0) if key == "shoulder_slope" else 1000.0
        for sex, col in (("male", "tab:blue"), ("female", "tab:red")):
            vals = np.array([m[key] for s, m in ok if s == sex]) * scale
            if len(vals):
                cov = np.mean((vals >= lo) & (vals <= hi))
                ax.hist(vals, bins=20, alpha=0.5, color=col, label=f"{sex} ({100 * cov:.0f}% in range)")
        ax.axvspan(lo, hi, color="0.85", zorder=-1, label="Table I range")
        ax.axvline(design.rest_measurements[key] * scale, color="k", ls="--", label="rest skin")
        ax.set_title(key.replace("_", " ") + (" (deg)" if key == "shoulder_slope" else " (mm)"))
        ax.legend(fontsize=7)
    fig.suptitle(f"population of {len(ok)} bodies vs. the imitable ranges of the paper's robot")
    save(fig, path, dpi=110)


def write_figures(design, out_dir="results/design") -> list[pathlib.Path]:
    """Write the three figures into ``out_dir``; returns their paths."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "patch_layout.png", out / "actuator_directions.png", out / "measurement_histograms.png"]
    patch_layout(design, paths[0])
    actuator_directions(design, paths[1])
    if design.target_measurements:
        measurement_histograms(design, paths[2])
    else:
        paths = paths[:2]
    return paths
