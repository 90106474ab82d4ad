"""Gyroscope readings of the soft-tissue simulation (experiments/softtissue.py): the rate of the
rocked unit, checked against central differences of its orientation R_world_unit(t) R_wobble(t)."""

import numpy as np
from scipy.spatial.transform import Rotation

from accmocap import load_model, make_motion
from accmocap.experiments.softtissue import Wobble, simulate_with_wobble
from accmocap.kinematics import sensor_model
from accmocap.simulate import ErrorModel
from accmocap.simulate.gyro import GYRO_IDEAL

CLEAN = ErrorModel(noise_mg=0.0, bias_mg=0, scale_pct=0, misalign_deg=0, attach_deg=0, position_error_mm=0,
                   range_g=0, adc_bits=0, time_offset_ms=0)


def test_wobbled_gyro_reads_the_rate_of_the_rocked_unit():
    model = load_model("arm")
    motion = make_motion("arm-swing", model)
    rate = 200.0
    wob = Wobble(2.0, (3.0, 6.0))
    sim = simulate_with_wobble(model, motion, 2.0, rate, CLEAN, wob, seed=4, gyro=GYRO_IDEAL)
    t = sim.recording.time_s
    # the same draws simulate_with_wobble made: ErrorModel.draw first, then the wobble
    rng = np.random.default_rng(4)
    CLEAN.draw(len(model.units), rng)
    axes, amp, fr, ph = wob.draw(len(model.units), rng)

    def R_world_rocked(tt):
        sk = sensor_model(model, *motion.evaluate(tt))
        out = np.empty_like(sk.R_world_unit)
        for k in range(len(model.units)):
            Rw = Rotation.from_rotvec((amp[k] * np.sin(2 * np.pi * fr[k] * tt + ph[k]))[:, None] * axes[k]).as_matrix()
            out[:, k] = sk.R_world_unit[:, k] @ Rw
        return out

    h = 1e-5
    tt = t[5:-5]
    Rp, Rm, R0 = R_world_rocked(tt + h), R_world_rocked(tt - h), R_world_rocked(tt)
    W = np.einsum("nkji,nkjl->nkil", R0, (Rp - Rm) / (2 * h))        # R^T dR/dt = [omega]x, unit frame
    omega_fd = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)
    err = np.abs(sim.recording.omega_radps[5:-5] - omega_fd).max()
    # central differences at h = 1e-5 s: truncation ~h^2 |omega'''| and rounding ~1e-16/h, both < 1e-6 rad/s
    assert err < 1e-6, err
    # the wobble's own rate is there (2 deg at 3-6 Hz: up to 1.3 rad/s; drawn amplitudes are 0.5-1 of it)
    plain = simulate_with_wobble(model, motion, 2.0, rate, CLEAN, None, seed=4, gyro=GYRO_IDEAL)
    assert np.abs(sim.recording.omega_radps - plain.recording.omega_radps).max() > 0.1
