"""Seed Fig. 8/10 in simulation: a 1-DOF pendulum with two units on one line through the hinge.

The raw readings are gravity plus motion acceleration and are not sinusoidal; the angle from a
single unit treated as gravity (seed eq. 2) is therefore wrong, and after the dual-unit separation
(seed eq. 32) the angle follows the true sinusoid.  Writes ``fig10.png`` and ``fig10.json``.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..angles.solve import solve_joint
from ..capture.pipeline import CapturePipeline
from ..model.load import load_model
from ..report.metrics import angle_error_rad, error_stats_deg
from ..simulate.errors import IDEAL
from ..motions import make_motion
from ..simulate.simulator import simulate

__all__ = ["run_fig10"]


def run_fig10(out: Path, seed: int = 0, noise_mg: float = 5.0, duration_s: float = 5.0, rate_hz: float = 100.0,
              echo=print) -> dict:
    """Simulate the pendulum (``pendulum`` preset, ``pendulum`` motion) and compare the angles."""
    from ..report.plots import plt       # pyplot on the Agg backend (set once, in report.plots)

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = load_model("pendulum")
    sim = simulate(model, make_motion("pendulum", model), duration_s=duration_s, rate_hz=rate_hz,
                   errors=replace(IDEAL, noise_mg=noise_mg), seed=seed)
    t, f = sim.recording.time_s, sim.recording.f_g
    truth = sim.truth.q_rad[:, 0]
    joint = model.joints[0]
    up = np.broadcast_to(model.up_world, (len(t), 3))
    angles, table = {}, {}
    for u in model.units:                                     # one unit read as gravity (seed eq. 2)
        fs = f[:, u.index] @ u.R_segment_unit.T
        angles[f"unit {u.name} as gravity"] = solve_joint(joint, up, fs, None)[0][:, 0]
    runs = {"gravity (mean of units)": ("gravity", {}), "dual, per sample (eq. 32)": ("dual", {"track_jerk_g_ps3": None}),
            "dual, tracked (default)": ("dual", {})}
    sds = {}
    for label, (meth, opts) in runs.items():
        res = CapturePipeline(model, method=meth, **opts).run(sim.recording).angles
        angles[label] = res.q_rad[:, 0]
        if res.sd_rad is not None:
            sds[label] = float(np.degrees(np.sqrt(np.mean(res.sd_rad[:, 0] ** 2))))
    for label, q in angles.items():
        e = error_stats_deg(np.degrees(angle_error_rad(q, truth)))
        table[label] = {"rmse_deg": e["rmse"], "max_deg": e["max"], **({"predicted_sd_deg": sds[label]} if label in sds else {})}

    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    for u in model.units:
        for c, comp in ((0, "x"), (1, "y")):
            ax0.plot(t, f[:, u.index, c], lw=1, label=f"{u.name}_{comp}")
    ax0.set_ylabel("reading [g]")
    ax0.set_title("raw readings: gravity plus motion acceleration, not sinusoidal")
    ax0.legend(fontsize=8, ncol=4)
    ax0.grid(alpha=0.3)
    ax1.plot(t, np.degrees(truth), "k-", lw=2.5, alpha=0.45, label="truth")
    for label in ("unit A as gravity", "unit B as gravity", "dual, per sample (eq. 32)"):
        ax1.plot(t, np.degrees(angles[label]), lw=1, label=f"{label} (RMSE {table[label]['rmse_deg']:.2f} deg)")
    ax1.set_ylabel("hinge angle [deg]")
    ax1.set_xlabel("time [s]")
    ax1.set_title("after separation (seed eq. 32) the angle follows the true sinusoid")
    ax1.legend(fontsize=7, loc="upper right", ncol=2, framealpha=0.9)
    ax1.grid(alpha=0.3)
    fig.suptitle(f"seed Fig. 10: pendulum, units at 0.15 m and 0.35 m (k = 2.33), {noise_mg:g} mg noise")
    fig.tight_layout()
    fig.savefig(out / "fig10.png", dpi=110)
    plt.close(fig)
    report = {"experiment": "fig10", "model": "pendulum", "motion": "pendulum (45 deg at 0.7 Hz)",
              "duration_s": duration_s, "rate_hz": rate_hz, "seed": seed, "noise_mg": noise_mg,
              "errors": "noise only (calibrated units)", "angle_errors": table}
    (out / "fig10.json").write_text(json.dumps(report, indent=2))
    echo(f"fig10: pendulum, {len(t)} frames, {noise_mg:g} mg noise (seed {seed})")
    echo(f"  {'estimate':32s} {'RMSE deg':>9s} {'max deg':>9s}")
    for label, r in table.items():
        echo(f"  {label:32s} {r['rmse_deg']:9.3f} {r['max_deg']:9.3f}")
    echo(f"wrote {out / 'fig10.png'} and {out / 'fig10.json'}")
    return report
