"""Contact sheet of a mission: what each view sees (the simulator's grey image above its depth), in flight order."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def contact_sheet(gray: np.ndarray, depth: np.ndarray, coverage: np.ndarray, path: str | Path, far: float,
                  cols: int = 6, title: str = "") -> Path:
    """Write a PNG grid: per view ``i`` its grey image [H, W] in [0, 1] over its depth [H, W] (metres, ``far`` on a
    miss, shown black), titled with the index and the coverage after it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v = len(gray)
    cols = max(1, min(cols, v))
    rows = math.ceil(v / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.0 * cols, 4.0 * rows + 0.4), squeeze=False)
    for k, ax in enumerate(axes.ravel()):
        ax.axis("off")
        if k >= v:
            continue
        d = np.asarray(depth[k], np.float64)
        hit = d < far
        dn = np.zeros_like(d)
        if hit.any():
            lo, hi = d[hit].min(), d[hit].max()
            dn[hit] = 1.0 - 0.8 * (d[hit] - lo) / max(hi - lo, 1e-9)  # near bright, far dim, miss black
        ax.imshow(np.concatenate([np.asarray(gray[k], np.float64), dn], axis=0), cmap="gray", vmin=0, vmax=1)
        ax.set_title(f"#{k}  {100 * coverage[k]:.1f} %", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
