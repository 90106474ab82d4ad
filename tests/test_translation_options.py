"""The root's options on the command line (issue 13 item 5 with issue 11 item 4): a free root's
``--translation-tau`` and ``--translation-sd``, and a moving root's ``--root-prior``, reach the
model-based method, are recorded in ``summary.json``, printed by ``inspect``, and are refused with one
line where they cannot apply."""

import json
import warnings

import numpy as np
import pytest

import accmocap as am
from accmocap.capture.options import MethodSettings
from accmocap.capture.pipeline import CapturePipeline
from accmocap.cli import main
from accmocap.errors import MethodOptionError
from accmocap.estimate.params import ModelParams
from accmocap.io.tables import read_angles_csv, read_recording_csv

MODEL = '''
[[joints]]
name = "pelvis"
parent = "world"
segment = "pelvis"
origin = [0.0, 1.0, 0.0]
axes = "yzx"
limits = [[-180, 180], [-90, 90], [-180, 180]]
free = true

[[joints]]
name = "knee"
parent = "pelvis"
segment = "shank"
origin = [0.0, -0.4, 0.0]
axes = "z"
limits = [[-150, 10]]

[[units]]
name = "p1"
segment = "pelvis"
position = [0.02, 0.0, 0.16]

[[units]]
name = "p2"
segment = "pelvis"
position = [-0.12, 0.08, 0.0]

[[units]]
name = "s1"
segment = "shank"
position = [0.04, -0.2, 0.0]
'''


@pytest.fixture(scope="module")
def free_rec(tmp_path_factory):
    d = tmp_path_factory.mktemp("free")
    (d / "model.toml").write_text(MODEL)
    m = am.model_from_toml(MODEL)
    held = am.PiecewiseStaticMotion(np.radians([[0, 5, 0, -20], [0, 10, -5, -40]]), hold_s=1.5)
    sim = am.simulate(m, held, errors=am.ErrorModel(noise_mg=5, bias_mg=0, scale_pct=0, misalign_deg=0), seed=3)
    am.write_recording_csv(d / "recording.csv", sim.recording)
    return m, d


def _sd_translation(table, m):
    return np.column_stack([table.extra[c + "_sd"] for c in m.translation_names])


def test_translation_options_reach_the_model_method_and_the_summary(free_rec, tmp_path):
    m, d = free_rec
    args = ["capture", str(d / "model.toml"), str(d / "recording.csv"), "--method", "model", "--noise-mg", "5"]
    assert main(args + ["--out", str(tmp_path / "a"), "--translation-tau", "1.5", "--translation-sd", "0.05"]) == 0
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    o = json.loads((tmp_path / "a" / "summary.json").read_text())["method_options"]
    assert (o["translation_tau_s"], o["translation_sd_m"]) == (1.5, 0.05)
    p = ModelParams()
    assert (o["defaults"]["translation_tau_s"], o["defaults"]["translation_sd_m"]) == (p.translation_tau_s,
                                                                                        p.translation_sd_m)
    # what the CLI wrote equals the library's method with the same keyword options (to the CSV's decimals)
    r = read_recording_csv(d / "recording.csv", m)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipe = CapturePipeline(m, method="model", noise_cov_g2={u: np.eye(3) * 25e-6 for u in m.unit_names},
                               translation_tau_s=1.5, translation_sd_m=0.05)
    ref, _ = pipe.step(pipe.init_state(), r)
    got = read_angles_csv(tmp_path / "a" / "angles.csv", m, allow_nan=True)
    np.testing.assert_allclose(got.q_rad, ref.q_rad, atol=np.radians(1e-6) * 0.51, equal_nan=True)
    tight = _sd_translation(got, m)
    default = _sd_translation(read_angles_csv(tmp_path / "b" / "angles.csv", m, allow_nan=True), m)
    np.testing.assert_allclose(tight, _sd_translation(ref, m), rtol=1e-5, atol=1e-6)
    # a prior half as wide gives a narrower translation sd once the filter has settled (the last second)
    assert np.all(np.median(tight[-100:], axis=0) < np.median(default[-100:], axis=0))


def test_inspect_prints_the_translation_defaults(capsys):
    assert main(["inspect", "arm"]) == 0
    out = capsys.readouterr().out
    p = ModelParams()
    assert f"--translation-tau {p.translation_tau_s:g} " in out and f"--translation-sd {p.translation_sd_m:g} " in out


@pytest.mark.parametrize("extra,words", [
    (["--method", "model", "--translation-tau", "0"], "translation_tau_s must be a positive number of seconds"),
    (["--method", "model", "--translation-sd", "nan"], "translation_sd_m must be a positive number of metres"),
    (["--method", "gravity", "--translation-tau", "1"], "but the method is 'gravity'"),
])
def test_bad_translation_options_stop_with_one_line(free_rec, tmp_path, capsys, extra, words):
    m, d = free_rec
    rc = main(["capture", str(d / "model.toml"), str(d / "recording.csv"), "--out", str(tmp_path / "x"), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and words in err and "Traceback" not in err


def test_translation_options_on_a_model_without_a_free_root_are_refused():
    arm = am.load_model("arm")
    with pytest.raises(MethodOptionError, match="model 'arm' has no free root joint"):
        MethodSettings(translation_sd_m=0.2).method_options(arm, "model")


def test_root_prior_reaches_the_model_method(tmp_path):
    """``--moving-root --root-prior centred``: the CLI's angles equal the library's with the same
    options (to the CSV's decimals) and differ from the random walk's."""
    arm = am.load_model("arm")
    sim = am.simulate(arm, am.make_motion("arm-swing", arm), duration_s=2.0, errors=am.ErrorModel(
        noise_mg=5, bias_mg=0, scale_pct=0, misalign_deg=0), seed=5)
    am.write_recording_csv(tmp_path / "rec.csv", sim.recording)
    args = ["capture", "arm", str(tmp_path / "rec.csv"), "--method", "model", "--noise-mg", "5", "--moving-root"]
    assert main(args + ["--out", str(tmp_path / "c"), "--root-prior", "centred"]) == 0
    assert main(args + ["--out", str(tmp_path / "w")]) == 0
    o = json.loads((tmp_path / "c" / "summary.json").read_text())["method_options"]
    assert o["root_prior"] == "centred" and o["defaults"]["root_prior"] == ModelParams().root_prior == "random-walk"
    r = read_recording_csv(tmp_path / "rec.csv", arm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipe = CapturePipeline(arm, method="model", noise_cov_g2={u: np.eye(3) * 25e-6 for u in arm.unit_names},
                               moving_root=True, root_prior="centred")
    ref, _ = pipe.step(pipe.init_state(), r)
    got = read_angles_csv(tmp_path / "c" / "angles.csv", arm)
    np.testing.assert_allclose(got.q_rad, ref.q_rad, atol=np.radians(1e-6) * 0.51)
    walk = read_angles_csv(tmp_path / "w" / "angles.csv", arm)
    assert np.abs(walk.q_rad - got.q_rad).max() > np.radians(1e-3)


def test_root_prior_needs_a_moving_root(tmp_path, capsys):
    arm = am.load_model("arm")
    with pytest.raises(MethodOptionError, match="give it with moving_root"):
        MethodSettings(root_prior="centred").method_options(arm, "model")
    with pytest.raises(MethodOptionError, match="root_prior must be one of random-walk, centred"):
        MethodSettings(root_prior="fixed")
    assert main(["inspect", "arm"]) == 0
    assert "--root-prior random-walk " in capsys.readouterr().out
