"""Reference-pose calibration (seed IV) against the simulator's true K and b."""


import numpy as np
import pytest

from accmocap.calibrate import axis_angle_errors_deg, calibrate_reference_poses
from accmocap.errors import CalibrationError, ObservabilityWarning
from accmocap.simulate import ErrorModel, psi_from_angles

from _calib_helpers import bench_session


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_twelve_poses_recover_axes_within_0p05_deg_and_bias_within_1mg(seed):
    model, sim = bench_session(seed)
    res = calibrate_reference_poses(model, sim.recording, sim.truth, params="full")
    assert res.report["poses"] == 12
    for k, name in enumerate(model.unit_names):
        c, true = res.units[name], sim.errors[k]
        assert axis_angle_errors_deg(c.K, true.K).max() < 0.05
        assert np.abs(c.bias_g - true.bias_g).max() < 1e-3
        # scales too (row norms of K), and the standard errors are honest (errors within 4 sd)
        assert np.abs(np.linalg.norm(c.K, axis=1) - true.scale).max() < 5e-4
        sd_b = np.array(c.std_errors["bias_mg"]) / 1e3
        assert np.all(np.abs(c.bias_g - true.bias_g) < 4 * sd_b + 1e-5)
        # the measured noise covariance matches the simulated 5 mg (plus 12-bit quantisation, lsb^2 / 12)
        sd = np.sqrt(np.diag(c.noise_cov_g2))
        expected = np.sqrt(true.noise_sd_g ** 2 + true.lsb_g ** 2 / 12)
        assert np.all(np.abs(sd / expected - 1) < 0.1)
        # residuals are at the noise level of a 10 s mean (5 mg / sqrt(500) = 0.22 mg)
        assert c.residuals["rms_mg"] < 0.6


def test_psi_model_recovers_the_seeds_six_angles():
    em = ErrorModel(noise_mg=5, bias_mg=0, scale_pct=0, misalign_deg=3, attach_deg=0, range_g=0, adc_bits=0)
    model, sim = bench_session(3, errors=em)
    res = calibrate_reference_poses(model, sim.recording, sim.truth, params="psi")
    for k, name in enumerate(model.unit_names):
        Psi_true = psi_from_angles(sim.errors[k].misalignment_rad)
        assert axis_angle_errors_deg(res.units[name].K, Psi_true.T).max() < 0.05
        assert res.units[name].bias_g is None


def test_alike_poses_warn_ill_conditioned():
    poses = [[a, 0] for a in (0, 2, 4, 6)] + [[a, 3] for a in (0, 3)]
    model, sim = bench_session(4, poses_deg=poses, hold_s=3.0)
    with pytest.warns(ObservabilityWarning, match="ill-conditioned"):
        res = calibrate_reference_poses(model, sim.recording, sim.truth, params="full")
    assert res.warnings and "condition number" in res.warnings[0]


def test_too_few_poses_is_an_error():
    model, sim = bench_session(5, poses_deg=[[0, 0], [60, 0], [0, 90]], hold_s=3.0)
    with pytest.raises(CalibrationError, match="needs at least 4"):
        calibrate_reference_poses(model, sim.recording, sim.truth, params="full")


def test_unknown_params_is_an_error():
    model, sim = bench_session(5, poses_deg=[[0, 0], [60, 0]], hold_s=2.0)
    with pytest.raises(CalibrationError, match="unknown reference-pose model"):
        calibrate_reference_poses(model, sim.recording, sim.truth, params="bogus")
