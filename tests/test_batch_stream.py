"""Batch equals stream, bit for bit, on a recording WITH static stretches (the table1 protocol: poses
held and joined by jumps), for every method; and the method options on the command line
(--noise-mg, --noise, --process-noise, --moving-root, --smooth)."""

import json
import warnings

import numpy as np
import pytest

from accmocap import load_model
from accmocap.capture.methods import METHODS
from accmocap.capture.pipeline import CapturePipeline
from accmocap.cli import main
from accmocap.estimate import ModelBasedMethod
from accmocap.estimate.params import ModelParams
from accmocap.io.tables import Recording, read_angles_csv, read_recording_csv
from accmocap import ErrorModel, make_motion, simulate

MODEL = "link2dof"


@pytest.fixture(scope="module")
def rest_rec():
    m = load_model(MODEL)
    sim = simulate(m, make_motion("table1", m), duration_s=6.0, rate_hz=100.0, errors=ErrorModel(), seed=4)
    return m, sim


@pytest.fixture(scope="module")
def rigid_rec():
    """An arm with three units per segment (so every method applies, rigid too), static poses joined
    by instant jumps."""
    from accmocap.model.body import BodyModel
    from accmocap.simulate.motions import PiecewiseStaticMotion
    m = BodyModel.build("rig3", [
        {"name": "sh", "parent": "world", "segment": "upper", "origin": [0, 0, 0], "axes": "zx",
         "limits": [[-90, 90], [-90, 90]]},
        {"name": "el", "parent": "upper", "segment": "fore", "origin": [0, -0.3, 0], "axes": "z",
         "limits": [[-10, 170]]}],
        [{"name": f"u{i}", "segment": "upper", "position": p}
         for i, p in enumerate([[0, -0.05, 0], [0, -0.25, 0], [0.03, -0.15, 0.02]])]
        + [{"name": f"f{i}", "segment": "fore", "position": p}
           for i, p in enumerate([[0, -0.05, 0], [0, -0.25, 0], [0.02, -0.12, -0.03]])])
    poses = np.radians([[0, 0, 10], [30, -20, 60], [-40, 30, 90], [10, 10, 20]])
    sim = simulate(m, PiecewiseStaticMotion(poses, 1.5), duration_s=6.0, rate_hz=100.0, errors=ErrorModel(), seed=5)
    return m, sim


def _methods(m):
    # accelerometer-only recordings here: methods that need gyroscopes (imu) are tested in test_imu_method.py
    return [n for n, (factory, _, applies, _) in METHODS.items()
            if applies(m) and not getattr(factory, "needs_gyro", False)]


def test_the_recording_has_static_stretches_and_the_default_paths_differ(rest_rec):
    # the premise: capture estimates the noise from static stretches, which streaming cannot
    m, sim = rest_rec
    res = CapturePipeline(m, method="model").run(sim.recording)
    assert res.summary["noise"]["source"] == "static"
    assert all(u["static_samples"] > 300 for u in res.summary["noise"]["units"].values())
    pipe = CapturePipeline(m, method="model")
    tab, _ = pipe.step(pipe.init_state(), sim.recording)
    assert not np.array_equal(tab.sd_rad, res.angles.sd_rad)      # 5 mg default vs the estimate


@pytest.mark.parametrize("which", ["rest_rec", "rigid_rec"])
@pytest.mark.parametrize("chunks", [[1] * 7 + [13, 250], [600]])
def test_stream_with_the_noise_capture_used_is_bit_identical(request, which, chunks):
    m, sim = request.getfixturevalue(which)
    rec = sim.recording
    names = _methods(m)
    assert which != "rigid_rec" or set(names) == {"gravity", "model", "dual", "rigid", "hybrid"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # dual leaves the third unit of a segment unused: it says so
        _check_bit_identical(m, rec, names, chunks)


def _check_bit_identical(m, rec, names, chunks):
    for name in names:
        batch = CapturePipeline(m, method=name).run(rec)
        cov = {u: np.asarray(q) for u, q in batch.summary["noise"]["cov_g2"].items()}
        pipe = CapturePipeline(m, method=name, noise_cov_g2=cov)
        state, parts, start = pipe.init_state(), [], 0
        sizes = list(chunks)
        while start < len(rec):
            n = sizes.pop(0) if sizes else 97
            tab, state = pipe.step(state, rec.slice(start, start + n))
            parts.append(tab)
            start += n
        q = np.concatenate([p.q_rad for p in parts])
        sd = np.concatenate([p.sd_rad for p in parts])
        assert np.array_equal(q, batch.angles.q_rad, equal_nan=True), name
        assert np.array_equal(sd, batch.angles.sd_rad, equal_nan=True), name
        for c in batch.angles.extra:
            assert np.array_equal(np.concatenate([p.extra[c] for p in parts]), batch.angles.extra[c]), (name, c)


def _same_angles(a, b, m):
    x, y = read_angles_csv(a, m), read_angles_csv(b, m)
    return np.array_equal(x.q_rad, y.q_rad, equal_nan=True) and np.array_equal(x.sd_rad, y.sd_rad, equal_nan=True) \
        and all(np.array_equal(x.extra[c], y.extra[c]) for c in x.extra if c in y.extra)


def test_cli_capture_then_stream_with_its_noise_file(rest_rec, tmp_path, capsys):
    m, sim = rest_rec
    sim.write(tmp_path / "s")
    rec = str(tmp_path / "s" / "recording.csv")
    for name in _methods(m):
        c, s = tmp_path / f"c_{name}", tmp_path / f"s_{name}"
        assert main(["capture", MODEL, rec, "--out", str(c), "--method", name]) == 0
        assert "noise.json" in capsys.readouterr().out
        noise = json.loads((c / "noise.json").read_text())
        assert noise["source"] == "static" and set(noise["units"]) == set(m.unit_names)
        assert main(["stream", MODEL, "--source", rec, "--out", str(s), "--method", name,
                     "--noise", str(c / "noise.json")]) == 0
        assert _same_angles(c / "angles.csv", s / "angles.csv", m), name
        # the same explicit noise level in both: also identical
        c2, s2 = tmp_path / f"c2_{name}", tmp_path / f"s2_{name}"
        assert main(["capture", MODEL, rec, "--out", str(c2), "--method", name, "--noise-mg", "3"]) == 0
        assert main(["stream", MODEL, "--source", rec, "--out", str(s2), "--method", name, "--noise-mg", "3"]) == 0
        assert _same_angles(c2 / "angles.csv", s2 / "angles.csv", m), name
        assert json.loads((c2 / "summary.json").read_text())["noise"]["source"] == "given"
    capsys.readouterr()


def test_options_reach_the_model_method_and_the_summary(rest_rec, tmp_path):
    m, sim = rest_rec
    sim.write(tmp_path / "s")
    rec = str(tmp_path / "s" / "recording.csv")
    out = tmp_path / "c"
    assert main(["capture", MODEL, rec, "--out", str(out), "--method", "model", "--noise-mg", "4",
                 "--process-noise", "500", "--moving-root", "--smooth"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    o = summary["method_options"]
    assert (o["noise_mg"], o["process_noise"], o["moving_root"], o["smooth"]) == (4.0, 500.0, True, True)
    assert o["defaults"]["process_noise_rad2ps5"] == ModelParams().jerk_psd
    # what the CLI wrote equals the method's own smoother with the same keyword options
    meth = ModelBasedMethod(m, noise_cov_g2={u: np.eye(3) * 16e-6 for u in m.unit_names}, jerk_psd=500.0,
                            moving_root=True)
    r = read_recording_csv(rec, m)            # the readings as the CLI read them (the CSV's decimals)
    ref = meth.smooth(r.time_s, r.f_g)
    got = read_angles_csv(out / "angles.csv", m)
    # the CSV holds 6 decimals of a degree
    np.testing.assert_allclose(got.q_rad, ref.q_rad, atol=np.radians(1e-6) * 0.51, equal_nan=True)


def test_inspect_prints_the_defaults(capsys):
    assert main(["inspect", "arm"]) == 0
    out = capsys.readouterr().out
    assert f"--process-noise {ModelParams().jerk_psd:g}" in out and "--noise-mg 5" in out and "--smooth" in out
    assert "--mounting-sd 2 " in out


def test_mounting_sd_reaches_the_gravity_method_and_the_summary(rest_rec, tmp_path):
    """The default capture (gravity) with --mounting-sd 0.5: recorded in summary.json, and the angles'
    sd equal the library's with mounting_sd_deg=0.5 (to the CSV's decimals), narrower than the default's."""
    m, sim = rest_rec
    sim.write(tmp_path / "s")
    rec = str(tmp_path / "s" / "recording.csv")
    assert main(["capture", MODEL, rec, "--out", str(tmp_path / "a"), "--noise-mg", "4", "--mounting-sd", "0.5"]) == 0
    assert main(["capture", MODEL, rec, "--out", str(tmp_path / "b"), "--noise-mg", "4"]) == 0
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["method_options"]["mounting_sd_deg"] == 0.5
    assert summary["method_options"]["defaults"]["mounting_sd_deg"] == 2.0
    r = read_recording_csv(rec, m)
    ref = CapturePipeline(m, method="gravity", mounting_sd_deg=0.5,
                          noise_cov_g2={u: np.eye(3) * 16e-6 for u in m.unit_names}).run(r)
    got = read_angles_csv(tmp_path / "a" / "angles.csv", m)
    wide = read_angles_csv(tmp_path / "b" / "angles.csv", m)
    np.testing.assert_allclose(got.sd_rad, ref.angles.sd_rad, rtol=1e-5, atol=np.radians(1e-6), equal_nan=True)
    assert np.nanmedian(got.sd_rad) < np.nanmedian(wide.sd_rad)


@pytest.mark.parametrize("args, words", [
    # the library names its option; the CLI adds its flag ("(command line: --noise-mg)")
    (["--noise-mg", "0"], "noise_mg must be a positive"),
    (["--noise-mg", "nan"], "noise_mg must be a positive"),
    (["--process-noise", "-1"], "process_noise must be a positive"),
    (["--method", "gravity", "--moving-root"], "use the method 'model'"),
    (["--method", "gravity", "--smooth"], "smooth"),      # capture: model only; stream: never
    (["--noise", "NOFILE.json"], "cannot read it"),
    (["--noise", "BADFILE"], "not an accmocap noise file"),
    (["--noise-mg", "3", "--noise", "BADFILE"], "not both"),
    (["--mounting-sd", "-1"], "mounting_sd_deg must be a number of degrees >= 0"),
    (["--method", "model", "--mounting-sd", "1"], "mounting_sd_deg sets the closed-form methods"),
])
def test_bad_option_values_exit_2_with_one_line(rest_rec, tmp_path, capsys, args, words):
    m, sim = rest_rec
    sim.write(tmp_path / "s")
    (tmp_path / "bad.json").write_text(json.dumps({"units": {}}))
    args = [str(tmp_path / "bad.json") if a == "BADFILE" else str(tmp_path / a) if a == "NOFILE.json" else a
            for a in args]
    rec = str(tmp_path / "s" / "recording.csv")
    for cmd in (["capture", MODEL, rec, "--out", str(tmp_path / "o")],
                ["stream", MODEL, "--source", rec, "--out", str(tmp_path / "o2")]):
        capsys.readouterr()
        assert main(cmd + args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        err = [e for e in err if not e.startswith("warning:")]
        assert len(err) == 1 and words in err[0], err


def test_stream_refuses_the_smoother(rest_rec, tmp_path, capsys):
    m, sim = rest_rec
    sim.write(tmp_path / "s")
    assert main(["stream", MODEL, "--source", str(tmp_path / "s" / "recording.csv"), "--smooth"]) == 2
    assert "whole recording" in capsys.readouterr().err
    pipe = CapturePipeline(m, method="model", smooth=True)
    with pytest.raises(Exception, match="whole recording"):
        pipe.step(pipe.init_state(), Recording(sim.recording.time_s[:5], sim.recording.f_g[:5], m.unit_names))


def test_batch_job_carries_the_options_into_its_outputs_and_fingerprint(rest_rec, tmp_path):
    from dataclasses import replace

    from accmocap.batch.jobs import Job
    from accmocap.batch.worker import job_fingerprint, process_job
    from accmocap.capture.options import MethodSettings
    m, sim = rest_rec
    sim.write(tmp_path / "s")
    rec = str(tmp_path / "s" / "recording.csv")
    job = Job(name="r", recording=rec, model=MODEL, method="model")
    with_opts = replace(job, settings=MethodSettings(noise_mg=3.0, process_noise=800.0))
    assert job_fingerprint(job) != job_fingerprint(with_opts)     # a rerun with other options is redone
    row = process_job(with_opts, str(tmp_path / "out"))
    assert row["status"] == "ok", row
    summary = json.loads((tmp_path / "out" / "r" / "summary.json").read_text())
    assert summary["method_options"]["process_noise"] == 800.0 and summary["noise"]["source"] == "given"
    # the same recording through stream with the same options: the same angles
    assert main(["stream", MODEL, "--source", rec, "--out", str(tmp_path / "st"), "--method", "model",
                 "--noise-mg", "3", "--process-noise", "800"]) == 0
    assert _same_angles(tmp_path / "out" / "r" / "angles.csv", tmp_path / "st" / "angles.csv", m)
