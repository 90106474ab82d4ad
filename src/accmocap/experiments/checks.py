"""``python -m accmocap.experiments.checks``: the model-based estimator at discontinuities, with its
recovery features on and off (the figures of ``docs/model-based.md``, "Recovery" and
"Uncertainty and flags").

* pose jumps: ``link2dof`` held in static poses, jumping instantly (10 s holds, 5 mg noise);
* gaps: the arm swing with frames dropped (5 mg noise, seed 1);
* start-up at rest: the ``arm`` held still at [30, 20, 60] deg with ideal units;
* the shoulder singularity: CMU right-arm takes under the methods table's "realistic" condition
  (needs the shared data; skipped where it is absent);
* small assumed noise (``docs/model-based.md``, "Small assumed noise"): the arm at rest with ideal
  units at 5, 1, 0.2, 0.05 mg assumed; the arm swing with the noise truly as assumed, at the
  default jerk PSD and at the PSD scaled with the noise^2.

"off" is ``recover_frames=0, gap_frames=0, static_startup=False, honest_sd=False``.  Errors are
wrapped to +-180 deg.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from ..angles import FLAG_SINGULAR
from ..errors import AccmocapError
from ..experiments.fig6 import FIXTURE_POSES_DEG
from ..io.tables import AnglesTable, Recording
from ..model import load_model
from ..report.metrics import angle_errors
from ..simulate import IDEAL, PiecewiseStaticMotion, StaticMotion, simulate
from ..motions import make_motion
from ..estimate.model_method import ModelBasedMethod

__all__ = ["main"]

OFF = {"recover_frames": 0, "gap_frames": 0, "static_startup": False, "honest_sd": False}
NOISE_ONLY = replace(IDEAL, noise_mg=5.0)


def _wrapped_deg(a_rad, b_rad):
    return np.abs((np.degrees(a_rad - b_rad) + 180.0) % 360.0 - 180.0)


def _run(model, rec, **options):
    meth = ModelBasedMethod(model, warn_unobservable=False, **options)
    out, state = meth.step(meth.init_state(), rec.time_s, rec.f_g, np.ones(rec.f_g.shape[:2], bool))
    return out, state


def _fmt(v):
    return ", ".join(f"{x:.2f}" for x in np.atleast_1d(v))


def pose_jumps(hold_s: float = 10.0):
    model = load_model("link2dof")
    for label, poses in (("4 poses", [[30, 20], [-40, 60], [10, -30], [45, 120]]), ("fig6 12 poses", FIXTURE_POSES_DEG)):
        sim = simulate(model, PiecewiseStaticMotion(np.radians(poses), hold_s), rate_hz=100.0, errors=NOISE_ONLY, seed=0)
        per = int(round(hold_s * 100))
        for tag, opts in (("off", OFF), ("on", {})):
            out, st = _run(model, sim.recording, **opts)
            e = _wrapped_deg(out.q_rad, sim.truth.q_rad)
            worst = [e[p * per + per // 2:(p + 1) * per].max() for p in range(len(poses))]
            print(f"jumps  {label:14s} {tag:3s}: worst error, 2nd half of each hold (deg): {_fmt(worst)}; "
                  f"restarts {st.get('restarts', 0)}")


def gaps():
    arm = load_model("arm")
    sim = simulate(arm, make_motion("arm-swing", arm), duration_s=10.0, rate_hz=100.0, errors=NOISE_ONLY, seed=1)
    rec = sim.recording
    for start, n in ((300, 10), (300, 50), (317, 200), (450, 100)):
        keep = np.r_[0:start, start + n:len(rec)]
        r = Recording(rec.time_s[keep], rec.f_g[keep], rec.unit_names)
        for tag, opts in (("off", OFF), ("on", {})):
            out, st = _run(arm, r, **opts)
            e = _wrapped_deg(out.q_rad, sim.truth.q_rad[keep])[start:]
            print(f"gap    {n / 100:.1f} s at {start / 100:.2f} s {tag:3s}: RMSE after the gap (deg): "
                  f"{_fmt(np.sqrt(np.mean(e ** 2, axis=0)))}; restarts {st.get('restarts', 0)}")


def static_start():
    arm = load_model("arm")
    q = np.radians([30.0, 20.0, 60.0])
    sim = simulate(arm, StaticMotion(q), duration_s=0.5, rate_hz=100.0, errors=IDEAL, seed=0)
    for tag, opts in (("off", OFF), ("on", {})):
        out, _ = _run(arm, sim.recording, **opts)
        e = np.degrees(np.abs(out.q_rad - q))
        print(f"static start, ideal arm {tag:3s}: max error, first 25 frames {e[:25].max():.4f} deg, "
              f"frames 25-50 {e[25:].max():.4f} deg")


def singularity(data_dir=None):
    from ..experiments.methods_table import CONDITIONS, _options
    from ..experiments.softtissue import simulate_with_wobble
    from ..humanmotion import human_motion
    arm = load_model("arm")
    joint_of_dof = np.concatenate([[ji] * j.ndof for ji, j in enumerate(arm.joints)])
    for name in ("cmu:131_01", "cmu:131_02", "cmu:131_03"):
        try:
            motion = human_motion(name, arm, data_dir=data_dir, side="right")
        except AccmocapError as exc:
            print(f"singular {name}: skipped ({exc})")
            continue
        for cond in ("realistic", "noise"):
            em, wobble = CONDITIONS[cond]
            sim = simulate_with_wobble(arm, motion, 10.0, 100.0, em, wobble, seed=0)
            for tag, opts in (("off", OFF), ("on", {})):
                out, _ = _run(arm, sim.recording, **_options(cond, "model", arm), **opts)
                e = _wrapped_deg(out.q_rad, sim.truth.q_rad)
                sd = np.degrees(out.sd_rad)
                sing = (out.joint_flags[:, joint_of_dof] & FLAG_SINGULAR) != 0
                big = e > 5.0
                print(f"singular {name} {cond:9s} {tag:3s}: frame-DOFs with error > 5 deg {int(big.sum())}, flagged "
                      f"or within 3 sd {int((big & (sing | (e < 3 * sd))).sum())}; frames flagged "
                      f"{100 * sing.any(axis=1).mean():.1f} %")


def low_noise():
    arm = load_model("arm")
    q = np.radians([30.0, 20.0, 60.0])
    rest = simulate(arm, StaticMotion(q), duration_s=0.5, rate_hz=100.0, errors=IDEAL, seed=0)
    swing = make_motion("arm-swing", arm)
    for sd_mg in (5.0, 1.0, 0.2, 0.05):
        cov = {u: np.eye(3) * (sd_mg / 1e3) ** 2 for u in arm.unit_names}
        out, _ = _run(arm, rest.recording, noise_cov_g2=cov)
        line = f"low noise {sd_mg:4g} mg: rest, ideal arm: max error {np.degrees(np.abs(out.q_rad - q)).max():.4f} deg"
        sim = simulate(arm, swing, duration_s=5.0, rate_hz=100.0, errors=replace(IDEAL, noise_mg=sd_mg), seed=0)
        for label, jerk in (("default jerk PSD", 2.0e3), ("jerk PSD x noise^2", 2.0e3 * (sd_mg / 5.0) ** 2)):
            meth = ModelBasedMethod(arm, warn_unobservable=False, noise_cov_g2=cov, jerk_psd=jerk)
            rec = sim.recording
            o, _ = meth.step(meth.init_state(), rec.time_s, rec.f_g, np.ones(rec.f_g.shape[:2], bool))
            est = AnglesTable(rec.time_s, o.q_rad, arm.dof_names, o.sd_rad)
            worst = max(e["rmse"] for e in angle_errors(est, sim.truth).values())
            line += f"; swing, {label}: worst-DOF RMSE {worst:.4f} deg"
        print(line)


def main():
    warnings.simplefilter("ignore")
    pose_jumps()
    gaps()
    static_start()
    low_noise()
    singularity()


if __name__ == "__main__":
    main()
