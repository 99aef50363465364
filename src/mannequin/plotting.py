"""Figures without a display: the headless (Agg) pyplot and one way to save a figure.

Nodes, CI and the benchmarks run without a display, so every chart uses the Agg backend.
"""

from __future__ import annotations

import os


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path, dpi: int = 120, tight: bool = True) -> str:
    """Lay ``fig`` out (``tight``), write it to ``path`` (folders created), close it; returns the path."""
    import matplotlib.pyplot as plt

    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
