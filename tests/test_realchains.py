"""Real-chain loaders (accmocap.experiments.realchains): a synthetic chain with known geometry is
recovered by the fit, the fit uses only the first part of a recording, and the real recordings in
../shared/data obey physical invariants (norm 1 g at rest, the truth's up direction at rest agrees
with gravity's)."""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from accmocap.experiments import realchains as rc
from accmocap.kinematics.forward import G0_MPS2, sensor_model
from accmocap.model.body import BodyModel


def _synthetic(n=4000, rate=100.0):
    """A 2-link hinge pendulum (z hinges) with known unit positions/mountings; returns the true model,
    times, body orientations (reference = segment frames rotated by known constants), accelerometer
    (m/s^2) and gyroscope (rad/s) readings."""
    R1 = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    R2 = Rotation.from_euler("xyz", [-15, 5, 70], degrees=True).as_matrix()
    model = BodyModel.build("syn", [
        {"name": "j1", "parent": "world", "segment": "a", "origin": [0, 0, 0], "axes": "z"},
        {"name": "j2", "parent": "a", "segment": "b", "origin": [0.02, -0.30, 0.01], "axes": "z"}],
        [{"name": "ua", "segment": "a", "position": [0.03, -0.15, 0.02], "rotation": R1.tolist()},
         {"name": "ub", "segment": "b", "position": [-0.02, -0.20, 0.03], "rotation": R2.tolist()}])
    t = np.arange(n) / rate
    # at rest for 4 s (the mounting fit's gravity samples), then q = A (1 - cos(w tau)), tau = t - 4 s
    A, w = np.radians([40.0, 55.0]), 2 * np.pi * np.array([0.37, 0.61])
    tau = np.maximum(t - 4.0, 0.0)[:, None]
    on = (t >= 4.0)[:, None]
    q = A * (1 - np.cos(w * tau))
    qd = on * A * w * np.sin(w * tau)
    qdd = on * A * w ** 2 * np.cos(w * tau)
    sk = sensor_model(model, q, qd, qdd)
    # reference body frames: the segment frames turned by constants (what an optical system reports)
    C = [Rotation.from_euler("xyz", [3, 50, -8], degrees=True).as_matrix(),
         Rotation.from_euler("xyz", [-40, 2, 11], degrees=True).as_matrix()]
    R_w_body = np.stack([sk.segments[s].R_world_segment @ C[i].T for i, s in enumerate(("a", "b"))], 1)
    return model, t, R_w_body, sk.f_unit_g * G0_MPS2, sk.omega_unit_radps, q


def test_fit_recovers_a_known_synthetic_chain():
    model, t, R_w_body, acc, gyr, q = _synthetic()
    segs = [rc._Seg("a", -1, "hinge", "z"), rc._Seg("b", 0, "hinge", "z")]
    chain = rc._build("syn", t, R_w_body, segs, acc, gyr, ["ua", "ub"], [0, 1], 0.3)
    # truth: the joint angles the readings were made from (zero pose = the rest at the start).
    # 1e-6 rad: the reference is exact, only rounding in the swing-twist decomposition
    np.testing.assert_allclose(chain.truth.q_rad, q, atol=1e-6)
    # geometry in the plane of motion: 2 mm (exact kinematics; the 5-sample smoothing of the
    # numerically differentiated rates and the small ridge leave ~1 mm errors).  Along the
    # hinges' common axis (z) a position changes no reading: the fit leaves it at 0 (the ridge)
    for u in ("ua", "ub"):
        np.testing.assert_allclose(chain.model.unit(u).position_m[:2], model.unit(u).position_m[:2], atol=2e-3)
        assert abs(chain.model.unit(u).position_m[2]) < 1e-6
    np.testing.assert_allclose(chain.model.joint("b_joint").origin_m[:2], model.joint("j2").origin_m[:2], atol=2e-3)
    # mounting: the unit's rotation in the segment frame, to 0.2 deg (the reference's angular rates are
    # central differences smoothed over 5 samples: ~0.1 deg of lag-induced misfit)
    for fitted, true in (("ua", "ua"), ("ub", "ub")):
        d = Rotation.from_matrix(chain.model.unit(fitted).R_segment_unit.T @ model.unit(true).R_segment_unit)
        assert np.degrees(d.magnitude()) < 0.2
    assert all(v < 1e-3 for v in chain.fit["axis_misfit_deg"].values())
    # the fitted model reproduces the readings (exact data: 1 mg)
    qd = np.gradient(q, t, axis=0)
    sk = sensor_model(chain.model, q, qd, np.gradient(qd, t, axis=0))
    err = np.abs(sk.f_unit_g[10:-10] - acc[10:-10] / G0_MPS2)
    assert np.percentile(err, 99) < 5e-3   # 5 mg: the numerical second derivative of the truth


def test_fit_uses_only_the_first_part():
    model, t, R_w_body, acc, gyr, q = _synthetic()
    segs = [rc._Seg("a", -1, "hinge", "z"), rc._Seg("b", 0, "hinge", "z")]
    a = rc._build("syn", t, R_w_body, segs, acc, gyr, ["ua", "ub"], [0, 1], 0.3)
    late = t >= a.fit_end_s
    acc2, gyr2 = acc.copy(), gyr.copy()
    acc2[late] *= 3.0          # the scored part changed beyond recognition
    gyr2[late] = -gyr2[late]
    b = rc._build("syn", t, R_w_body, segs, acc2, gyr2, ["ua", "ub"], [0, 1], 0.3)
    for u in ("ua", "ub"):
        np.testing.assert_array_equal(a.model.unit(u).position_m, b.model.unit(u).position_m)
        np.testing.assert_array_equal(a.model.unit(u).R_segment_unit, b.model.unit(u).R_segment_unit)
    assert a.fit["unit_scale"] == b.fit["unit_scale"]
    assert a.score_mask.sum() == late.sum() and not a.score_mask[~late].any()


@pytest.mark.parametrize("name", rc.REAL_CHAINS)
def test_real_chain_invariants(shared_data, name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c = rc.load_real_chain(name, shared_data)
    assert c.recording.unit_names == c.model.unit_names
    assert np.all(np.diff(c.recording.time_s) > 0)
    assert set(c.scored_dofs) <= set(c.model.dof_names)
    f = c.recording.f_g
    # units whose raw norm at rest is 0.96-1.01 g (OpenAXES' ADXL355 reads 0.967 g): the fitted scale
    # is within 5 % of one
    assert all(0.95 < s < 1.05 for s in c.fit["unit_scale"].values())
    # at rest in the SCORED part (not used by the scale fit) the scaled readings have norm 1 g within
    # 1.5 % (scale drift and the rest detector's residual motion)
    rest = c.rest & c.score_mask
    if rest.sum() < 20:        # DIODEM is at rest 1 % of the time: use the calmest 5 % of the scored part
        dev = np.abs(np.linalg.norm(f, axis=2) - 1).max(axis=1)
        rest = c.score_mask & (dev < np.percentile(dev[c.score_mask], 5))
        tol_norm, tol_deg = 0.03, 6.0
    else:
        tol_norm, tol_deg = 0.015, 3.0
    assert rest.sum() >= 20
    norms = np.linalg.norm(f[rest], axis=2)
    assert np.all(np.abs(np.median(norms, axis=0) - 1.0) < tol_norm)
    # the truth at rest agrees with gravity: the reading predicted from the truth angles and the fitted
    # mounting (zero rates) points where the unit's reading does.  Tolerance: 3 deg (the references'
    # own marker-to-IMU misalignment is 3-4.5 deg before fitting, README; the fit brings it to ~1 deg),
    # 6 deg for DIODEM's calmest moving samples (motion acceleration of ~0.03 g is left)
    q = c.truth.q_rad[rest]
    ok = np.isfinite(q).all(axis=1)
    # DOFs a chain cannot observe are still in the truth (the heading of a root): fill NaN ones with 0
    pred = sensor_model(c.model, np.nan_to_num(q[ok]), 0 * q[ok], 0 * q[ok]).f_unit_g
    meas = f[rest][ok]
    cosang = np.sum(pred * meas, axis=2) / np.linalg.norm(pred, axis=2) / np.linalg.norm(meas, axis=2)
    ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    assert np.all(np.median(ang, axis=0) < tol_deg), dict(zip(c.model.unit_names, np.median(ang, axis=0)))
    # every scored DOF has truth on most of the scored part; missing samples are counted in notes
    qs = c.truth.q_rad[c.score_mask][:, [c.model.dof_names.index(d) for d in c.scored_dofs]]
    assert np.isfinite(qs).mean() > 0.8
