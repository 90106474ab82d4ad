"""Plots (matplotlib, Agg): angle traces against truth, and 3-D stick figures.

The one place the Agg backend is chosen: other modules that draw take ``plt`` from here
(``from ..report.plots import plt``), inside the function that draws, so that importing them
does not import matplotlib."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..io.figures import angles_figure  # noqa: E402
from ..io.tables import AnglesTable  # noqa: E402
from ..kinematics.forward import forward_kinematics  # noqa: E402
from ..model.body import BodyModel  # noqa: E402

__all__ = ["plot_angles", "plot_stick_figures", "segment_points"]


def plot_angles(path: Path, estimates: dict[str, AnglesTable], truth: AnglesTable | None = None,
                title: str = "") -> Path:
    """One panel per DOF: each estimate (with its +-1.96 sd band when given) and the truth, degrees
    (:func:`accmocap.io.figures.angles_figure`, also what ``AnglesTable.plot`` draws)."""
    fig = angles_figure(estimates, truth, title=title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def segment_points(model: BodyModel, q_rad: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Line segments (start, end), world frame, metres, for a stick figure at each frame of q (N, D).

    Each segment is drawn from its joint to its child joints, or to its farthest unit when it has none.
    """
    segs = forward_kinematics(model, np.nan_to_num(q_rad))
    lines = []
    for j in model.joints:
        s = segs[j.segment]
        ends = [c.origin_m for c in model.children(j)]
        if not ends:
            pts = [u.position_m for u in model.units_on(j.segment)]
            ends = [max(pts, key=np.linalg.norm)] if pts else [np.array([0.0, -0.1, 0.0])]
        for e in ends:
            lines.append((s.p_world_m, s.p_world_m + s.R_world_segment @ e))
    return lines


def plot_stick_figures(path: Path, model: BodyModel, time_s: np.ndarray, q_est: np.ndarray,
                       q_true: np.ndarray | None, instants_s: list[float],
                       others: dict[str, np.ndarray] | None = None, label: str = "estimate") -> Path:
    """3-D stick figure (x forward, y up, z right) of the truth, the estimate and optional other
    estimates (name -> (N, D) radians) at a few instants."""
    fig = plt.figure(figsize=(3.3 * len(instants_s), 3.8))
    series = [(q_true, "k-", "truth", 5, 0.35)] if q_true is not None else []
    series.append((q_est, "C1-", label, 2.5, 1.0))
    for i, (name, q) in enumerate((others or {}).items()):
        series.append((q, f"C{i + 2}--", name, 1.5, 0.9))
    for i, t0 in enumerate(instants_s):
        n = int(np.argmin(np.abs(time_s - t0)))
        ax = fig.add_subplot(1, len(instants_s), i + 1, projection="3d")
        for q, style, lab, lw, alpha in series:
            for k, (a, b) in enumerate(segment_points(model, q[n:n + 1])):
                # draw with world y up: matplotlib's z axis shows world y
                ax.plot([a[0, 0], b[0, 0]], [a[0, 2], b[0, 2]], [a[0, 1], b[0, 1]], style, lw=lw, alpha=alpha,
                        label=lab if k == 0 else None)
        ax.scatter([0], [0], [0], color="k", s=12)
        r = 0.6
        ax.set_xlim(-r, r), ax.set_ylim(-r, r), ax.set_zlim(-r, r)
        ax.set_box_aspect((1, 1, 1))
        for setter in (ax.set_xticks, ax.set_yticks, ax.set_zticks):
            setter([-0.5, 0, 0.5])
        ax.tick_params(labelsize=6, pad=0)
        ax.set_xlabel("x fwd [m]", fontsize=7, labelpad=-4), ax.set_ylabel("z right [m]", fontsize=7, labelpad=-4)
        ax.set_zlabel("y up [m]", fontsize=7, labelpad=-4)
        ax.set_title(f"t = {time_s[n]:.2f} s", fontsize=9)
        ax.view_init(elev=10, azim=-75)
    fig.axes[0].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
