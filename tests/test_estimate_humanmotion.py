"""Real human arm motion (BVH, .mot) mapped onto the arm preset, and the estimator on it."""

from dataclasses import replace

import numpy as np
import pytest

from accmocap.errors import MotionError
from accmocap.humanmotion import arm_angles_from_bvh, arm_angles_from_mot, human_motion
from accmocap.io.bvh import parse_bvh, read_bvh
from accmocap.io.mot import read_mot
from accmocap.kinematics import axis_rotation, forward_kinematics
from accmocap.model import load_model
from accmocap.capture import CapturePipeline
from accmocap.simulate import IDEAL, simulate

ARM = load_model("arm")


def _mirror_bvh(n=40):
    """Torso with two arms mirrored in the x = 0 plane (CMU axes: x left, y up, z forward)."""
    def arm(side, sgn):
        return f"""    JOINT {side}Collar
    {{
      OFFSET 0 0 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT {side}Shoulder
      {{
        OFFSET {sgn * 0.17} 0.08 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT {side}Elbow
        {{
          OFFSET 0 -0.25 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT {side}Wrist
          {{
            OFFSET 0 -0.2 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            End Site
            {{
              OFFSET 0 -0.05 0
            }}
          }}
        }}
      }}
    }}
"""
    head = "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n" \
           "  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n" \
           "  JOINT Chest2\n  {\n    OFFSET 0 0.2 0\n    CHANNELS 3 Zrotation Yrotation Xrotation\n" \
           + arm("Left", 1) + arm("Right", -1) + "  }\n}\n"
    t = np.linspace(0, 1, n)
    rows = []
    for tk in t:
        z, x, y = 40 * np.sin(3 * tk), 30 * np.sin(2 * tk + 1), 20 * tk      # right shoulder ZXY
        ez, ex, ey = 60 * tk, 10 * np.sin(tk), 5.0                            # right elbow
        torso = [0.1, 1.0, 0.3, 10 * tk, 20 * tk, -5 * tk, 3 * tk, -7 * tk, 4.0]
        # mirror in x: Rz(a) -> Rz(-a), Ry(b) -> Ry(-b), Rx(c) -> Rx(c); channels Z X Y
        left = [0, 0, 0, -z, x, -y, -ez, ex, -ey, 0, 0, 0]
        right = [0, 0, 0, z, x, y, ez, ex, ey, 0, 0, 0]
        rows.append(" ".join(f"{v:.6f}" for v in torso + left + right))
    return parse_bvh(head + f"MOTION\nFrames: {n}\nFrame Time: 0.025\n" + "\n".join(rows) + "\n", source="mirror.bvh")


def test_bvh_mapping_reproduces_directions_and_elbow_angle():
    bvh = _mirror_bvh()
    t, q = arm_angles_from_bvh(bvh, ARM, side="right")
    g = bvh.global_poses()
    # independent: the BVH's own upper-arm and forearm directions in the torso frame, CMU -> accmocap axes
    C = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)
    R_wt = g["Chest2"][0]
    d_ua = np.einsum("ij,nkj,nk->ni", C, R_wt, g["RightElbow"][1] - g["RightShoulder"][1])
    d_fa = np.einsum("ij,nkj,nk->ni", C, R_wt, g["RightWrist"][1] - g["RightElbow"][1])
    segs = forward_kinematics(ARM, q)
    ua = segs["upper_arm"].R_world_segment @ np.array([0, -1.0, 0])
    fa = segs["forearm"].R_world_segment @ np.array([0, -1.0, 0])
    np.testing.assert_allclose(ua, d_ua / np.linalg.norm(d_ua, axis=1, keepdims=True), atol=1e-9)
    cos_true = np.einsum("ni,ni->n", d_ua, d_fa) / np.linalg.norm(d_ua, axis=1) / np.linalg.norm(d_fa, axis=1)
    np.testing.assert_allclose(np.einsum("ni,ni->n", ua, fa), cos_true, atol=1e-9)


def test_left_arm_is_mirrored_onto_the_preset():
    bvh = _mirror_bvh()
    _, qr = arm_angles_from_bvh(bvh, ARM, side="right")
    _, ql = arm_angles_from_bvh(bvh, ARM, side="left")
    np.testing.assert_allclose(ql, qr, atol=1e-9)


def test_mot_mapping_matches_opensim_humerus_direction(shared_data):
    mot = read_mot(shared_data / "opensim_opensense" / "mot" / "subject02_running_arms_ik.mot")
    t, q = arm_angles_from_mot(mot, ARM)
    # OpenSim's shoulder: Rz(arm_flex) Rx(arm_add) Ry(arm_rot); humerus long axis -y
    R = axis_rotation("z", mot.column("arm_flex_r")) @ axis_rotation("x", mot.column("arm_add_r")) \
        @ axis_rotation("y", mot.column("arm_rot_r"))
    d_osim = R @ np.array([0, -1.0, 0])
    ua = forward_kinematics(ARM, q)["upper_arm"].R_world_segment @ np.array([0, -1.0, 0])
    np.testing.assert_allclose(ua, d_osim, atol=1e-12)
    np.testing.assert_allclose(q[:, 2], mot.column("elbow_flex_r"))
    assert abs(t[-1] - 9.983) < 1e-9


def test_real_cmu_take_starts_with_the_arm_down(shared_data):
    t, q = arm_angles_from_bvh(read_bvh(shared_data / "cmu_bvh" / "scaled_131_01.bvh"), ARM)
    assert len(t) == 995
    assert np.all(np.abs(np.degrees(q[0, :2])) < 15)     # standing still at the start: arm hanging


def test_named_motions_resolve(shared_data):
    m = human_motion("cmu:131_03", data_dir=shared_data)
    assert abs(m.default_duration_s - 1247 / 120.0) < 0.01
    m = human_motion("opensim:arm26", data_dir=shared_data)
    q, _, _ = m.evaluate(np.array([1.0]))
    assert abs(np.degrees(q[0, 2]) - 90) < 3       # elbow ends near 90 deg (low-passed)


def test_errors(shared_data, tmp_path):
    with pytest.raises(MotionError, match="unknown human motion"):
        human_motion("cmu:999")
    with pytest.raises(MotionError, match="DOFs shoulder_1"):
        human_motion("cmu:131_01", load_model("pendulum"), data_dir=shared_data)
    with pytest.raises(MotionError, match="not found"):
        human_motion("cmu:131_01", data_dir=tmp_path / "nothing")
    with pytest.raises(MotionError, match="expected columns"):
        arm_angles_from_mot(read_mot(shared_data / "opensim_opensense" / "mot" / "subject01_walk1_ik.mot"), ARM)


@pytest.mark.parametrize("name", ["cmu:131_01", "opensense:running"])
def test_model_estimator_on_real_human_arm_motion(shared_data, name):
    motion = human_motion(name, data_dir=shared_data)
    sim = simulate(ARM, motion, duration_s=4.0, rate_hz=100.0, errors=replace(IDEAL, noise_mg=5.0), seed=3)
    res = CapturePipeline(ARM, method="model").run(sim.recording)
    rmse = np.degrees(np.sqrt(np.mean((res.angles.q_rad - sim.truth.q_rad) ** 2, axis=0)))
    assert rmse.max() < 0.25, rmse    # measured 0.09-0.17 deg on these 4 s (seed 3); 0.25 deg as in docs/human-motion.md


def test_running_with_pelvis_as_moving_root(shared_data):
    m = human_motion("opensense:running", data_dir=shared_data, with_root=True)
    t = np.linspace(1.0, 3.0, 201)
    h = 1e-4
    p, a = m.root(t)
    # the root acceleration is the second derivative of the root position (central differences)
    fd = (m.root(t + h)[0] - 2 * p + m.root(t - h)[0]) / h ** 2
    np.testing.assert_allclose(fd, a, atol=1e-3 * np.abs(a).max())
    assert np.abs(a[:, 1]).max() > 5.0                       # running: the pelvis bounces (m/s^2)
    sim = simulate(ARM, m, duration_s=3.0, rate_hz=100.0, errors=replace(IDEAL, noise_mg=5.0), seed=1)
    res = CapturePipeline(ARM, method="model", moving_root=True, root_prior="centred").run(sim.recording)
    e = np.degrees(res.angles.q_rad - sim.truth.q_rad)
    err = np.sqrt(np.mean(e ** 2, axis=0))
    assert err[1:].max() < 2.0, err                           # abduction and elbow tracked (measured 0.48, 0.22)
    # flexion is what the root's sagittal acceleration looks like to the accelerometers; the "centred"
    # root prior (the body stays near a centre: its acceleration averages out) tells them apart:
    # measured 5.9 deg RMSE over these 3 s (start-up included), against 17.4 with the random walk
    assert err[0] < 10.0, err
    # and where it is far off, it says so: every frame > 5 deg off is flagged singular or within 3 sd
    sd = np.degrees(res.angles.sd_rad[:, 0])
    flagged = (res.angles.extra["shoulder_flags"] & 1) > 0
    big = np.abs(e[:, 0]) > 5.0
    assert np.all(flagged[big] | (np.abs(e[big, 0]) <= 3.0 * sd[big]))
    walk = CapturePipeline(ARM, method="model", moving_root=True, root_prior="random-walk",
                           root_accel_psd=3000.0).run(sim.recording)
    err_walk = np.sqrt(np.mean(np.degrees(walk.angles.q_rad[:, 0] - sim.truth.q_rad[:, 0]) ** 2))
    assert err_walk > 2.0 * err[0], (err_walk, err[0])      # the random walk holds a forward acceleration
    with pytest.raises(MotionError, match="with_root is available for OpenSim .mot"):
        human_motion("cmu:131_01", data_dir=shared_data, with_root=True)


def test_model_estimator_flags_its_large_errors_near_the_shoulder_singularity(shared_data):
    """cmu:131_01, right arm, the methods table's "realistic" condition: the arm passes through
    shoulder_2 = -90 deg (shoulder_1 spins about the upper arm) and the filter loses 5-160 deg for a
    few tenths of a second.  Every such frame must be flagged singular or covered by the sd."""
    from accmocap.angles import FLAG_SINGULAR
    from accmocap.experiments.methods_table import CONDITIONS, _options
    from accmocap.experiments.softtissue import simulate_with_wobble

    motion = human_motion("cmu:131_01", ARM, data_dir=shared_data, side="right")
    joint_of_dof = np.concatenate([[ji] * j.ndof for ji, j in enumerate(ARM.joints)])
    flagged_frac = {}
    for cond in ("realistic", "noise"):
        em, wobble = CONDITIONS[cond]
        sim = simulate_with_wobble(ARM, motion, 10.0, 100.0, em, wobble, seed=0)
        res = CapturePipeline(ARM, method="model", **_options(cond, "model", ARM)).run(sim.recording).angles
        err = np.abs((np.degrees(res.q_rad - sim.truth.q_rad) + 180) % 360 - 180)
        sd = np.degrees(res.sd_rad)
        flags = np.stack([res.extra[f"{j.name}_flags"] for j in ARM.joints], axis=1)
        singular = (flags[:, joint_of_dof] & FLAG_SINGULAR) != 0            # (N, D)
        flagged_frac[cond] = singular.any(axis=1).mean()
        big = err > 5.0
        if cond == "realistic":
            assert big.sum() > 50                       # the case is still hard (measured 133 frame-DOFs)
            honest = singular | (err < 3 * sd)
            assert (big & honest).sum() >= 0.95 * big.sum(), (big.sum(), (big & honest).sum())  # 133 of 133; before: 0
        else:
            assert not big.any()
    assert flagged_frac["noise"] < 0.01 and flagged_frac["realistic"] < 0.3, flagged_frac   # 0.0 and 0.13
