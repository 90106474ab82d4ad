"""Issue 11's failing cases for the model-based method, reproduced with the project's simulator.

Every registered method that applies, through ``CapturePipeline.run`` (batch, noise estimated from
static stretches): worst-DOF RMSE (deg), coverage of +-1.96 sd (pooled over DOFs) and run time.

* ``chain3-medium``: 3 segments with one unit each (off the segment axis), 6 DOF, 0.3-0.6 Hz, 4 mg;
* ``arm1-quasistatic`` / ``arm1-singular``: the arm with one unit per segment (shoulder "zx", elbow
  "z"), 2 mg, 60 s, slow; the second passes shoulder_1 = 90 deg (where shoulder_2 turns about the
  vertical);
* ``arm-slow``: the arm at 0.07-0.12 Hz, 5 mg (where the sd was too wide);
* ``arm-swing-realistic``: the seed's arm swing with uncalibrated units (20 mg bias, 2 % scale,
  1 deg misalignment), 3 deg mounting and 10 mm position errors, 5 ms timing offsets;
* ``arm-swing-noise``: the same swing with 5 mg white noise only;
* ``--spikes``: a 50 g, 1e300 or NaN reading in unit 0 at t = 1 s of a 6 s arm swing.

    PYTHONPATH=src python benchmarks/filter_cases.py [case ...] [--spikes]
"""
import sys
import time
import warnings
import numpy as np
from dataclasses import replace
from accmocap.model.load import load_model, model_from_toml, preset_path
from accmocap.motions import make_motion
from accmocap.simulate import IDEAL, REALISTIC, SinusoidMotion, simulate
from accmocap.capture import CapturePipeline, METHODS
warnings.simplefilter("ignore")

CHAIN3 = '''
name = "chain3"
gravity = [0.0, -1.0, 0.0]
[[joints]]
name = "j1"
parent = "world"
segment = "s1"
origin = [0.0, 0.0, 0.0]
axes = "zx"
[[joints]]
name = "j2"
parent = "s1"
segment = "s2"
origin = [0.0, -0.30, 0.0]
axes = "zx"
[[joints]]
name = "j3"
parent = "s2"
segment = "s3"
origin = [0.0, -0.25, 0.0]
axes = "zx"
[[units]]
name = "u1"
segment = "s1"
position = [0.03, -0.20, 0.02]
[[units]]
name = "u2"
segment = "s2"
position = [0.0, -0.15, 0.03]
[[units]]
name = "u3"
segment = "s3"
position = [0.02, -0.12, 0.0]
'''

ARM1 = open(preset_path("arm")).read()
ARM1 = ARM1.replace('''[[units]]
name = "ua_near"
segment = "upper_arm"
position = [0.0, -0.10, 0.0]
''', '').replace('''[[units]]
name = "fa_near"
segment = "forearm"
position = [0.0, -0.08, 0.0]
''', '').replace('name = "arm"', 'name = "arm1"')

D = np.radians


def cases():
    out = []
    m = model_from_toml(CHAIN3)
    mot = SinusoidMotion(D([20, 10, 20, 10, 25, -10]), D([30, 20, 30, 20, 30, 20]), np.array([0.4, 0.3, 0.5, 0.35, 0.6, 0.45]),
                         np.array([0, 1, 2, 3, 4, 5.0]), 20.0)
    out.append(("chain3-medium", m, mot, replace(IDEAL, noise_mg=4.0), 20.0))
    m = model_from_toml(ARM1)
    mot = SinusoidMotion(D([50, 0, 60]), D([45, 20, 40]), np.array([0.04, 0.03, 0.05]), np.array([-np.pi/2, 0.3, 0.0]), 60.0)
    out.append(("arm1-quasistatic", m, mot, replace(IDEAL, noise_mg=2.0), 60.0))
    mot = SinusoidMotion(D([45, 0, 60]), D([45, 25, 40]), np.array([0.05, 0.035, 0.04]), np.array([-np.pi/2, 0.0, 0.0]), 60.0)
    out.append(("arm1-singular", m, mot, replace(IDEAL, noise_mg=2.0), 60.0))
    arm = load_model("arm")
    mot = SinusoidMotion(D([30, 10, 60]), D([20, 8, 30]), np.array([0.1, 0.07, 0.12]), np.array([0, 1, 2.0]), 30.0)
    out.append(("arm-slow", arm, mot, replace(IDEAL, noise_mg=5.0), 30.0))
    out.append(("arm-swing-realistic", arm, make_motion("arm-swing", arm),
                replace(REALISTIC, attach_deg=3.0, position_error_mm=10.0, time_offset_ms=5.0), 20.0))
    out.append(("arm-swing-noise", arm, make_motion("arm-swing", arm), replace(IDEAL, noise_mg=5.0), 10.0))
    return out


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def evaluate(only=None, methods=None, options=None):
    rows = []
    for name, m, mot, err, dur in cases():
        if only and name not in only:
            continue
        sim = simulate(m, mot, duration_s=dur, rate_hz=100.0, errors=err, seed=1)
        for meth in methods or [k for k, v in METHODS.items() if v[2](m)]:
            t0 = time.perf_counter()
            opts = (options or {}).get(meth, {})
            r = CapturePipeline(m, method=meth, **opts).run(sim.recording)
            el = time.perf_counter() - t0
            e = wrap(r.angles.q_rad - sim.truth.q_rad)
            sd = r.angles.sd_rad
            ok = np.isfinite(e) & np.isfinite(sd)
            rmse = np.degrees(np.sqrt(np.nanmean(np.where(ok, e, np.nan) ** 2, axis=0)))
            cov = float(np.mean(np.abs(e[ok]) <= 1.96 * sd[ok])) if ok.any() else np.nan
            fl = sum(int(np.count_nonzero(r.angles.extra[f"{j.name}_flags"])) for j in m.joints)
            rows.append((name, meth, rmse.max(), cov, el, np.round(rmse, 2).tolist()))
            print(f"{name:22s} {meth:8s} worst {rmse.max():8.2f} deg  cov {100*cov:5.1f} %  {el:5.1f}s  {np.round(rmse,2).tolist()}", flush=True)
    return rows


def spikes():
    from accmocap.io.tables import Recording
    arm = load_model("arm")
    sim = simulate(arm, make_motion("arm-swing", arm), duration_s=6.0, rate_hz=100.0,
                   errors=replace(IDEAL, noise_mg=5.0), seed=0)
    rec = sim.recording

    def err(tab):
        return np.abs((np.degrees(tab.q_rad - sim.truth.q_rad) + 180) % 360 - 180)

    for meth in [k for k, v in METHODS.items() if v[2](arm)]:
        ec = err(CapturePipeline(arm, method=meth).run(rec).angles)
        for val in (50.0, 1e300, np.nan):
            f = rec.f_g.copy()
            f[100, 0, 0] = val
            a = CapturePipeline(arm, method=meth).run(Recording(rec.time_s, f, rec.unit_names)).angles
            e = err(a)
            flags = np.stack([a.extra[f"{j.name}_flags"] for j in arm.joints], 1)
            nan_unflagged = int((np.isnan(a.q_rad).any(1) & (flags == 0).all(1)).sum())
            print(f"{meth:8s} {val:8.3g}: status {a.extra[arm.unit_names[0] + '_status'][100]}, RMSE from t=1.5 s "
                  f"{np.round(np.sqrt(np.nanmean(e[150:] ** 2, 0)), 2).tolist()} (clean "
                  f"{np.round(np.sqrt(np.mean(ec[150:] ** 2, 0)), 2).tolist()}), NaN rows with flags 0: {nan_unflagged}",
                  flush=True)


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if "--spikes" in sys.argv:
        spikes()
    else:
        evaluate(args or None)
