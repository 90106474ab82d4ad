"""The gravity method's float32 option (``GravityMethod(dtype="float32")``, ``capture --dtype float32``).

What float32 is, by design: the readings rounded to float32 once on the way in, the arithmetic float64
(the compiled kernels and the numpy reference alike), the angles and sd rounded to float32 once on the
way out.  So the independent reference is the float64 method (tested against closed forms elsewhere) on
the float32-rounded readings, its output rounded: the float32 method must equal it bit for bit, on both
paths, chunked.  The compiled and numpy float32 paths then agree as their float64 twins do
(``tests/test_kernels_jit.py``: 1e-12), to a float32 rounding more: F32_ULPS float32 spacings of the value.
Against float64 on the unrounded readings the cost is the rounding of the readings, measured
(``docs/fusion.md``, "float32") and bounded here by the stated tolerances.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import accmocap as am
from accmocap import _jit
from accmocap.cli import main
from accmocap.errors import MethodError
from accmocap.flags import Flag
from accmocap.methods.gravity import GravityMethod

N = 240 if _jit.HAVE_NUMBA else 40
F32_ULPS = 2
"""Compiled vs numpy float32: two float64 results 1e-12 apart round to the same or neighbouring float32."""
SINGULAR_TOL = 1e-6
"""The angles' sd in a sample with a singular joint: not a stable number on either float64 path
(``tests/test_kernels_jit.py``, SINGULAR_TOL); the same tolerance, relative to max(1, |sd|)."""
ANGLE_TOL_DEG = 2e-3
"""float32 vs float64, random readings, any pose: measured max 1.3e-3 deg over 1.1e6 angle values
(arm, fullbody; a joint near its singular pose amplifies the readings' rounding, 6e-8 relative)."""
ANGLE_TOL_SWING_DEG = 2e-5
"""float32 vs float64 on the seed's arm swing through capture: measured max 6.8e-6 deg."""
SD_REL_TOL = 1e-5
"""float32 vs float64, the sd's relative difference away from samples with a singular joint: measured
max 2.5e-6 (random readings), 5.9e-8 (arm swing)."""


def _random_readings(model, n, rng):
    f = rng.normal(size=(n, len(model.units), 3)) * 0.3
    f[..., 1] += 1.0
    f[rng.uniform(size=f.shape[:2]) < 0.03] = np.nan
    f[5:9] = np.nan                                      # every unit missing: held angles
    valid = rng.uniform(size=f.shape[:2]) > 0.05
    return np.arange(n) / 100.0, f, valid


def _method(model, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return GravityMethod(model, **kw)


def _run(meth, t, f, valid, cuts, compiled):
    """The method chunk by chunk: (q, sd, flags, last state); ``compiled``: the compiled pass called
    directly (plain Python where numba is absent), else the numpy path."""
    state, res = meth.init_state(), []
    for a, b in cuts:
        if compiled == "chain only":      # the compiled chain beside the numpy motion variance (ACCMOCAP_JIT=0)
            with _jit.jit_disabled():
                out, state = meth._step_compiled(state, t[a:b], f[a:b], valid[a:b])
        elif compiled:
            out, state = meth._step_compiled(state, t[a:b], f[a:b], valid[a:b])
        else:
            with _jit.jit_disabled():
                out, state = meth.step(state, t[a:b], f[a:b], valid[a:b])
        res.append(out)
    return (np.concatenate([r.q_rad for r in res]), np.concatenate([r.sd_rad for r in res]),
            np.concatenate([r.joint_flags for r in res]), state)


def _same_state(a, b, key):
    if isinstance(a, dict) or isinstance(b, dict):
        assert isinstance(a, dict) and isinstance(b, dict) and a.keys() == b.keys(), key
        for k in a:
            _same_state(a[k], b[k], f"{key}.{k}")
        return
    if a is None or b is None:
        assert a is None and b is None, key
        return
    np.testing.assert_array_equal(np.asarray(a, float), np.asarray(b, float), err_msg=key)


CASES = [("arm", {}), ("fullbody", {}), ("pendulum", {"singular_deg": 30.0}),
         ("arm", {"motion_tau_s": 0.0, "mounting_sd_deg": 0.0})]


@pytest.mark.parametrize("name, options", CASES)
@pytest.mark.parametrize("compiled", [True, False, "chain only"])
def test_float32_is_float64_arithmetic_on_float32_readings(name, options, compiled):
    """Bit for bit: the float32 method == the float64 method on the readings rounded to float32, its
    angles and sd rounded to float32; flags and the state (float64) equal; chunked."""
    model = am.load_model(name)
    m32, m64 = _method(model, dtype="float32", **options), _method(model, **options)
    n = 3 * N
    t, f, valid = _random_readings(model, n, np.random.default_rng(11))
    cuts = [(0, N), (N, N + 1), (N + 1, n)]
    q32, s32, fl32, st32 = _run(m32, t, f, valid, cuts, compiled)
    q64, s64, fl64, st64 = _run(m64, t, f.astype(np.float32).astype(np.float64), valid, cuts, compiled)
    assert q32.dtype == np.float32 and s32.dtype == np.float32 and q64.dtype == np.float64
    np.testing.assert_array_equal(q32, q64.astype(np.float32))
    np.testing.assert_array_equal(s32, s64.astype(np.float32))
    np.testing.assert_array_equal(fl32, fl64)
    assert (fl32 & Flag.NO_DATA).any() and (fl32 & Flag.UNIT_EXCLUDED).any()
    for key in st64:
        _same_state(st32[key], st64[key], key)


def _close32(a, b, tol64, what):
    """|a - b| <= F32_ULPS float32 spacings of b + tol64 max(1, |b|), NaN where NaN."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=what)
    ok = ~np.isnan(b)
    bound = F32_ULPS * np.spacing(np.abs(b[ok]).astype(np.float32)).astype(np.float64) \
        + tol64 * np.maximum(1.0, np.abs(b[ok]))
    bad = np.abs(a[ok] - b[ok]) > bound
    assert not bad.any(), f"{what}: {bad.sum()} values apart by up to {np.abs(a[ok] - b[ok]).max():.3g}"


@pytest.mark.parametrize("name, options", CASES)
def test_float32_compiled_equals_numpy(name, options):
    """The compiled float32 pass against the numpy float32 path, chunked: angles to F32_ULPS float32
    spacings (+1e-12), sd too except in samples with a singular joint (SINGULAR_TOL there); flags,
    NaN patterns equal."""
    model = am.load_model(name)
    meth = _method(model, dtype="float32", **options)
    assert meth._chain is not None
    n = 3 * N
    t, f, valid = _random_readings(model, n, np.random.default_rng(7))
    cuts = [(0, N), (N, N + 1), (N + 1, n)]
    q1, s1, f1, st1 = _run(meth, t, f, valid, cuts, True)
    q2, s2, f2, st2 = _run(meth, t, f, valid, cuts, False)
    assert q1.dtype == q2.dtype == s1.dtype == s2.dtype == np.float32
    np.testing.assert_array_equal(f1, f2)
    _close32(q1, q2, 1e-12, "q")
    sing = ((f2 & Flag.SINGULAR) != 0).any(axis=1)
    _close32(s1[~sing], s2[~sing], 1e-12, "sd")
    _close32(s1[sing], s2[sing], SINGULAR_TOL, "sd at singular samples")
    np.testing.assert_allclose(st1["prev_q"], st2["prev_q"], rtol=0, atol=1e-12)


def _diff_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(b)
    return np.degrees(np.abs(np.angle(np.exp(1j * (a[ok] - b[ok])))))    # a branch at +-pi is no difference


def _sd_rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(b) & (b > 0)
    return np.abs(a[ok] / b[ok] - 1.0)


def test_float32_against_float64_random_poses():
    """Random readings on the arm and fullbody (every direction, near-singular poses among them): the
    angles within ANGLE_TOL_DEG of float64, the sd within SD_REL_TOL (relative) in samples without a
    singular joint; the flags equal."""
    rng = np.random.default_rng(5)
    for name, n in (("arm", 20 * N), ("fullbody", 2 * N)):
        model = am.load_model(name)
        k = len(model.units)
        f = rng.normal(size=(n, k, 3))
        f *= rng.uniform(0.95, 1.05, (n, k, 1)) / np.linalg.norm(f, axis=2, keepdims=True)
        t, valid = np.arange(n) / 100.0, np.ones((n, k), bool)
        outs = []
        for d in ("float32", "float64"):
            m = _method(model, dtype=d)
            outs.append(m.step(m.init_state(), t, f, valid)[0])
        o32, o64 = outs
        np.testing.assert_array_equal(o32.joint_flags, o64.joint_flags)
        assert _diff_deg(o32.q_rad, o64.q_rad).max() <= ANGLE_TOL_DEG, name
        sing = ((o64.joint_flags & Flag.SINGULAR) != 0).any(axis=1)
        assert (~sing).any() and _sd_rel(o32.sd_rad[~sing], o64.sd_rad[~sing]).max() <= SD_REL_TOL, name


def test_capture_float32_arm_swing():
    """``accmocap.capture(..., dtype="float32")`` on the seed's arm swing (realistic errors, noise
    estimated): float32 angles and sd within ANGLE_TOL_SWING_DEG and SD_REL_TOL of float64; the flags and
    status columns equal; the default is float64 and ``dtype="float64"`` gives it bit for bit."""
    model = am.load_model("arm")
    sim = am.simulate(model, am.make_motion("arm-swing", model), duration_s=N / 10.0, errors=am.REALISTIC, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = am.capture(model, sim.recording, method="gravity")
        a2 = am.capture(model, sim.recording, method="gravity", dtype="float64")
        b = am.capture(model, sim.recording, method="gravity", dtype="float32")
    assert a.angles.q_rad.dtype == np.float64 and b.angles.q_rad.dtype == b.angles.sd_rad.dtype == np.float32
    np.testing.assert_array_equal(a.angles.q_rad, a2.angles.q_rad)
    np.testing.assert_array_equal(a.angles.sd_rad, a2.angles.sd_rad)
    assert _diff_deg(b.angles.q_rad, a.angles.q_rad).max() <= ANGLE_TOL_SWING_DEG
    assert _sd_rel(b.angles.sd_rad, a.angles.sd_rad).max() <= SD_REL_TOL
    assert a.angles.extra.keys() == b.angles.extra.keys()
    for c in a.angles.extra:
        np.testing.assert_array_equal(a.angles.extra[c], b.angles.extra[c], err_msg=c)


def test_dtype_values():
    model = am.load_model("pendulum")
    assert _method(model).dtype == "float64"
    assert _method(model, dtype=np.float32).dtype == "float32"
    for bad in ("float16", "double", np.int32):
        with pytest.raises(MethodError, match="dtype must be one of float64, float32"):
            _method(model, dtype=bad)


def test_cli_capture_dtype_float32(tmp_path, capsys):
    """``capture --method gravity --dtype float32``: recorded in summary.json, said on the terminal, the
    angles those of the library's float32 method (to the CSV's decimals), and ``stream --dtype float32``
    writes the same text; with another method: exit 2."""
    m = am.load_model("link2dof")
    sim = am.simulate(m, am.make_motion("table1", m), duration_s=4.0, rate_hz=50.0, errors=am.REALISTIC, seed=3)
    sim.write(tmp_path / "s")
    rec = str(tmp_path / "s" / "recording.csv")
    assert main(["capture", "link2dof", rec, "--out", str(tmp_path / "c"), "--method", "gravity",
                 "--noise-mg", "4", "--dtype", "float32"]) == 0
    out = capsys.readouterr().out
    assert "float32" in out
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["method_options"]["dtype"] == "float32"
    assert summary["method_options"]["defaults"]["dtype"] == "float64"
    r = am.read_recording_csv(rec, m)
    ref = am.CapturePipeline(m, method="gravity", dtype="float32",
                             noise_cov_g2={u: np.eye(3) * 16e-6 for u in m.unit_names}).run(r)
    got = am.read_angles_csv(tmp_path / "c" / "angles.csv", m)
    np.testing.assert_allclose(got.q_rad, ref.angles.q_rad, rtol=0, atol=np.radians(1e-6), equal_nan=True)
    np.testing.assert_allclose(got.sd_rad, ref.angles.sd_rad, rtol=1e-5, atol=np.radians(1e-6), equal_nan=True)
    # stream, one frame at a time, writes the same angles (the batch-equals-stream rule holds for float32)
    assert main(["stream", "link2dof", "--source", rec, "--out", str(tmp_path / "s"), "--method", "gravity",
                 "--noise-mg", "4", "--dtype", "float32"]) == 0
    streamed = am.read_angles_csv(tmp_path / "s" / "angles.csv", m)
    np.testing.assert_array_equal(streamed.q_rad, got.q_rad)
    np.testing.assert_array_equal(streamed.sd_rad, got.sd_rad)
    capsys.readouterr()
    assert main(["capture", "link2dof", rec, "--out", str(tmp_path / "d"), "--method", "model",
                 "--dtype", "float32"]) == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 1 and "dtype float32 is an option of the gravity method only" in err


def test_inspect_prints_the_dtype_default(capsys):
    assert main(["inspect", "link2dof"]) == 0
    assert "--dtype float64" in capsys.readouterr().out
