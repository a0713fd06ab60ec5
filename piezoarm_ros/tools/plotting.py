"""Figures (matplotlib, Agg backend): mode shapes on the arm's geometry."""
from __future__ import annotations

import numpy as np

from ..core.model import Model


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_mode_shapes(model: Model, path: str, count: int = 4) -> None:
    """Draw the undeformed arm and the first ``count`` mode shapes (each scaled to 15% of the
    arm's reach), one panel per mode, titled with its frequency in Hz."""
    plt = _figure()
    arm = model.arm
    st = arm.structure
    count = max(1, min(count, model.modes.omega.size))
    xy = np.array([[nd.x, nd.y] for nd in st.nodes])
    reach = float(np.ptp(xy, axis=0).max())
    fig, axes = plt.subplots(1, count, figsize=(4 * count, 4), squeeze=False)
    for i, ax in enumerate(axes[0]):
        q = arm.system.T @ model.modes.shapes[:, i]
        d = q.reshape(-1, 3)[:, :2]
        scale = 0.15 * reach / max(float(np.abs(d).max()), 1e-300)
        for e in st.elements:
            ax.plot(xy[[e.i, e.j], 0], xy[[e.i, e.j], 1], color="0.7", lw=1)
            p = xy[[e.i, e.j]] + scale * d[[e.i, e.j]]
            ax.plot(p[:, 0], p[:, 1], color="C3" if e.patch is not None else "C0", lw=2)
        ax.plot(*xy[arm.node_index["11"]], "ks", ms=6)
        ax.set_title(f"mode {i + 1}: {model.modes.frequencies_hz[i]:.4g} Hz")
        ax.set_xlabel("X [m]")
        ax.set_ylabel("Y [m]")
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
    fig.suptitle("mode shapes (grey: undeformed; red: elements with piezo patches; square: end-effector)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
