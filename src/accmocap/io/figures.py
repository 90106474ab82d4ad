"""The angles figure: one panel per DOF, each estimate with its +-1.96 sd band, and the truth.

The demo's figure style (``docs/img/demo-angles.png``): truth thick, black, half transparent; each
estimate a thin line with its band in the same colour; angles in degrees, time in seconds.  The
figure is drawn with whatever matplotlib backend is active (inline in a notebook; the report code
chooses Agg for files), so importing this module chooses no backend.
"""

from __future__ import annotations

import numpy as np

from ..errors import RecordingFormatError
from .tables import AnglesTable

__all__ = ["angles_figure", "BAND_SD"]

BAND_SD = 1.96
"""Half-width of the drawn band in standard deviations (95 % for a normal error)."""


def angles_figure(estimates: dict[str, AnglesTable], truth: AnglesTable | None = None, *, title: str = "",
                  dofs: list[str] | None = None, band_sd: float = BAND_SD):
    """A matplotlib ``Figure``: a panel per DOF of ``dofs`` (default: the first estimate's DOFs).

    ``estimates``: label -> table; a DOF an estimate lacks is left out of that estimate's lines.
    ``band_sd``: the band is ``angle +- band_sd * sd`` where the table has sd (0: no band).
    """
    import matplotlib.pyplot as plt
    if not estimates:
        raise RecordingFormatError("angles_figure: no angles table to draw; pass {label: table}")
    first = next(iter(estimates.values()))
    names = list(dofs) if dofs is not None else list(first.dof_names)
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.3 * len(names)), sharex=True, squeeze=False)
    for k, name in enumerate(names):
        ax = axes[k, 0]
        if truth is not None and name in truth.dof_names:
            ax.plot(truth.time_s, np.degrees(truth.q_rad[:, truth.dof_names.index(name)]), "k-", lw=2.2,
                    alpha=0.5, label="truth")
        for label, est in estimates.items():
            if name not in est.dof_names:
                continue
            i = est.dof_names.index(name)
            y = np.degrees(est.q_rad[:, i])
            (line,) = ax.plot(est.time_s, y, lw=1.0, label=label)
            if est.sd_rad is not None and band_sd > 0:
                sd = np.degrees(est.sd_rad[:, i])
                ax.fill_between(est.time_s, y - band_sd * sd, y + band_sd * sd, color=line.get_color(),
                                alpha=0.2, lw=0)
        ax.set_ylabel(f"{name} [deg]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=4)
    axes[-1, 0].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
