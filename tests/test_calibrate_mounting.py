"""Mounting calibration (R_attach) from static body poses and from a functional motion."""


import numpy as np
import pytest

from accmocap import ErrorModel, load_model, simulate
from accmocap.calibrate import calibrate_mounting, rotation_angle_deg
from accmocap.errors import CalibrationError, ObservabilityWarning
from accmocap.simulate import PiecewiseStaticMotion, TableMotion

MOUNT = ErrorModel(noise_mg=5, bias_mg=0, scale_pct=0, misalign_deg=0, attach_deg=3, position_error_mm=0,
                   range_g=5, adc_bits=12, time_offset_ms=0)


@pytest.mark.parametrize("seed", [0, 1])
def test_two_poses_60_deg_apart_give_mounting_within_0p5_deg(seed):
    m = load_model("arm")
    sim = simulate(m, PiecewiseStaticMotion(np.radians([[0, 0, 0], [60, 0, 0]]), 10.0), rate_hz=50, errors=MOUNT,
                   seed=seed)
    res = calibrate_mounting(m, sim.recording, sim.truth)
    assert not res.warnings
    for name, e in zip(m.unit_names, sim.errors):
        c = res.units[name]
        err = rotation_angle_deg(c.R_attach, e.R_attach)
        assert rotation_angle_deg(np.eye(3), e.R_attach) > 1.0     # there was something to find
        assert err < 0.5
        sd = np.array(c.std_errors["rotation_sd_deg_about_unit_axes"])
        assert np.all(sd < 0.2) and err < 5 * np.linalg.norm(sd)
        assert [p["residual_deg"] < 0.2 for p in c.residuals["per_pose"]] == [True, True]


def test_one_pose_names_the_unobservable_rotation_and_functional_motion_recovers_it():
    m = load_model("arm")
    # arm hanging for 5 s, elbow flexes 0 -> 90 -> 0 deg over 10 s (upper arm still), hanging again
    t = np.arange(0, 20.001, 0.05)
    el = np.where((t > 5) & (t < 15), 45 * (1 - np.cos(2 * np.pi * (t - 5) / 10)), 0.0)
    q = np.radians(np.column_stack([np.zeros_like(t), np.zeros_like(t), el]))
    sim = simulate(m, TableMotion(t, q), rate_hz=50, errors=MOUNT, seed=5)
    with pytest.warns(ObservabilityWarning, match="is unobservable") as rec:
        static = calibrate_mounting(m, sim.recording, sim.truth, functional=False)
    msgs = [str(w.message) for w in rec]
    assert sum("segment 'forearm' axis [0.0, 1.0, 0.0] is unobservable" in x for x in msgs) == 2
    assert sum("segment 'upper_arm' axis [0.0, 1.0, 0.0] is unobservable" in x for x in msgs) == 2
    with pytest.warns(ObservabilityWarning, match="segment 'upper_arm'"):
        func = calibrate_mounting(m, sim.recording, sim.truth, functional=True)
    assert [f["dof"] for f in func.report["functional_stretches"]] == ["elbow_1"]
    for name, e in zip(m.unit_names, sim.errors):
        s_err = rotation_angle_deg(static.units[name].R_attach, e.R_attach)
        f_err = rotation_angle_deg(func.units[name].R_attach, e.R_attach)
        if name.startswith("fa_"):
            assert func.units[name].residuals["functional_motions"] == 1
            assert f_err < 0.5 < s_err             # the rotation about the forearm's long axis is found
            assert not func.units[name].std_errors["unobservable"]
        else:                                      # the upper arm did not move: still unobservable
            assert func.units[name].std_errors["unobservable"]


def test_mounting_needs_a_static_pose():
    m = load_model("pendulum")
    from accmocap import make_motion
    sim = simulate(m, make_motion("pendulum", m), duration_s=4, rate_hz=50, errors=MOUNT, seed=1)
    with pytest.raises(CalibrationError, match="no static stretch"):
        calibrate_mounting(m, sim.recording, sim.truth)
