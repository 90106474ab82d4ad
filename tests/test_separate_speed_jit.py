"""The compiled kernels of the ``dual`` and ``rigid`` methods (accmocap.separate._kernels) against
their numpy twins in accmocap.separate.method, the reference.

Random readings (arbitrary directions, so every branch, limit and singular case of the solve is
visited), random invalid units with samples where none is valid, NaN readings, framed joints (axes
given as vectors and a frame rotation), 1-, 2- and 3-DOF joints, a previous frame or none.

Tolerances.  The separated vectors are compared for equality: both paths sum the same products in
the same order.  The angles and flags are compared for equality where the joint's frame is the
parent's (the solve does the same float64 operations, and squares summed in numpy's einsum order);
for framed joints numpy turns the vectors into the axes frame with a BLAS product (which may fuse a
multiply-add), so there the angles are compared to 1e-12 (a few roundoffs, ~1e-16, through the
atan2's conditioning away from a singular pose) and the flags away from the samples where a
roundoff decides (a limit or the singular threshold within 1e-9).  The sd to 1e-12 relative to
max(1, |sd|) (a few roundoffs: ``J C J^T`` summed in another order); at singular poses the
regularised Jacobian is ~1e6 and the variance there to SINGULAR_TOL (as in tests/test_kernels_jit.py).

Without numba the kernels still run as plain Python (``accmocap._jit.njit`` returns the function):
the tests then call them directly on fewer samples, so their logic is tested in the core-only CI.
"""

from __future__ import annotations

import warnings
import zlib
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import accmocap as am
from accmocap import _jit
from accmocap.flags import Flag
from accmocap.model.body import BodyModel
from accmocap.separate.method import SeparationMethod

N = 400 if _jit.HAVE_NUMBA else 30
TOL = 1e-12
SINGULAR_TOL = 1e-6


def _chain_model(seed):
    """A three-segment chain: a framed 2-DOF root (vector axes and a frame rotation), a 3-DOF 'zxy'
    joint with limits, a framed 1-DOF joint; three units per segment at random positions and
    orientations."""
    rng = np.random.default_rng(seed)
    B = Rotation.random(random_state=seed).as_matrix()
    F = Rotation.random(random_state=seed + 1).as_matrix()
    a = Rotation.random(random_state=seed + 2).as_matrix()[:, 0]
    joints = [
        {"name": "j1", "parent": "world", "segment": "s1", "origin": [0, 0, 0],
         "axes": [B[:, 0].tolist(), B[:, 1].tolist()], "frame_rotation": F.tolist()},
        {"name": "j2", "parent": "s1", "segment": "s2", "origin": [0.0, -0.3, 0.02], "axes": "zxy",
         "limits": [[-120, 120], [-80, 80], [-60, 60]]},
        {"name": "j3", "parent": "s2", "segment": "s3", "origin": [0.01, -0.25, 0.0], "axes": [a.tolist()],
         "limits": [[-10, 150]]},
    ]
    units = []
    for s in ("s1", "s2", "s3"):
        for k in range(3):
            R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
            p = [float(x) for x in rng.normal(0, 0.03, 3) + [0.0, -0.06 * (k + 1), 0.0]]
            units.append({"name": f"{s}_{k}", "segment": s, "position": p, "rotation": R.tolist()})
    return BodyModel.build(f"chain{seed}", joints, units)


def _arm_plus_one():
    arm = am.load_model("arm")
    d = arm.to_dict()
    units = d["units"] + [{"name": "ua_side", "segment": "upper_arm", "position": [0.03, -0.18, 0.0]},
                          {"name": "fa_side", "segment": "forearm", "position": [0.03, -0.15, 0.0]}]
    return arm.replace_units(units)


MODELS = {"arm": lambda: am.load_model("arm"), "arm+1": _arm_plus_one, "fullbody": lambda: am.load_model("fullbody"),
          "chain7": lambda: _chain_model(7), "chain11": lambda: _chain_model(11)}
CASES = [(name, mode) for name in MODELS for mode in ("dual", "rigid")
         if not (mode == "rigid" and name in ("arm", "fullbody"))]     # rigid needs 3 units on a segment


def _method(model, mode, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SeparationMethod(model, mode=mode, warn_geometry=False, warn_unobservable=False, **kw)


def _readings(model, n, rng):
    """Random directions at sizes near 1 g, NaN readings, invalid units and samples with none valid."""
    k = len(model.units)
    f = rng.normal(size=(n, k, 3))
    f *= rng.uniform(0.5, 1.5, (n, k, 1)) / np.linalg.norm(f, axis=2, keepdims=True)
    f[rng.uniform(size=(n, k)) < 0.03] = np.nan
    valid = rng.uniform(size=(n, k)) > 0.1
    valid[5:9] = False
    return f, valid


def _framed(model):
    from accmocap.angles.solve import joint_plan
    return {j.name: joint_plan(j, None).framed for j in model.joints}


def _close(x, y, what, tol=TOL, mask=None):
    x, y = np.asarray(x, float), np.asarray(y, float)
    assert x.shape == y.shape, what
    assert np.array_equal(np.isnan(x), np.isnan(y)), what
    err = np.abs(x - y) / np.maximum(1.0, np.abs(y))
    if mask is not None:
        err = err[mask]
    err = err[np.isfinite(err)]
    assert err.size == 0 or err.max() <= tol, (what, float(err.max()))


def _compare_outputs(method, got, ref, tag):
    model = method.model
    framed = _framed(model)
    for ji, j in enumerate(model.joints):
        sl = j.dof_slice
        t = f"{tag} {j.name}"
        if framed[j.name]:
            _close(got.q_rad[:, sl], ref.q_rad[:, sl], t + " q")
            # flags: equal wherever no roundoff decides; the ones that differ must be rare
            assert np.mean(got.flags[:, ji] != ref.flags[:, ji]) <= 0.01, t + " flags"
        else:
            np.testing.assert_array_equal(got.q_rad[:, sl], ref.q_rad[:, sl], err_msg=t + " q")
            np.testing.assert_array_equal(got.flags[:, ji], ref.flags[:, ji], err_msg=t + " flags")
        if ref.sd_rad is not None:
            steady = (ref.flags[:, ji] & Flag.SINGULAR) == 0
            agree = got.flags[:, ji] == ref.flags[:, ji]
            _close(got.sd_rad[:, sl], ref.sd_rad[:, sl], t + " sd", mask=(steady & agree)[:, None].repeat(j.ndof, 1))
            _close(got.sd_rad[:, sl], ref.sd_rad[:, sl], t + " sd (singular)", tol=SINGULAR_TOL,
                   mask=(~steady & agree)[:, None].repeat(j.ndof, 1))


@pytest.mark.parametrize("name, mode", CASES, ids=[f"{n}-{m}" for n, m in CASES])
def test_kernels_equal_numpy_parts(name, mode):
    """Each kernel against its numpy twin on the same inputs (runs with and without numba)."""
    model = MODELS[name]()
    rng = np.random.default_rng(zlib.crc32(f"{name}-{mode}".encode()))
    meth = _method(model, mode)
    for valid_given in (False, True):
        f, valid = _readings(model, N, rng)
        if not valid_given:
            f = np.nan_to_num(f, nan=0.3)
            valid = None
        with _jit.jit_disabled():
            est_ref = meth.segment_estimates(f, valid)
            extra_ref = meth._extra_var(f, valid, est_ref)
        for with_extra in (True, False):
            est, extra = meth._estimates_compiled(f, valid, with_extra)
            assert est.keys() == est_ref.keys()
            for key, ref in est_ref.items():
                got = est[key]
                np.testing.assert_array_equal(got[0], ref[0], err_msg=f"{key} u")     # same sums, same order
                for a, b in zip(got[1:], ref[1:]):
                    np.testing.assert_array_equal(a, b, err_msg=f"{key}")
            if with_extra:
                assert extra.keys() == extra_ref.keys()
                for key in extra_ref:
                    _close(extra[key], extra_ref[key], f"{key} extra")
            else:
                assert extra is None
        # the joints, with and without a previous frame, tracker factors per sample or constant
        for prev in (None, rng.uniform(-1, 1, model.ndof)):
            scale = {k: (rng.uniform(0.2, 1.0, N) if i % 2 else 0.7) for i, k in enumerate(est_ref)}
            outs = []
            for fn in (meth._joints_numpy, meth._joints_compiled):
                q = np.zeros((N, model.ndof))
                sd = np.zeros((N, model.ndof))
                flags = np.zeros((N, len(model.joints)), np.int64)
                fn(est_ref, extra_ref, scale, prev, q, sd, flags)
                outs.append((q, sd, flags))
            ref, got = (SimpleNamespace(q_rad=q, sd_rad=sd, flags=fl) for q, sd, fl in outs)
            _compare_outputs(meth, got, ref, f"{name} {mode} valid={valid_given} prev={prev is not None}")


@pytest.mark.skipif(not _jit.HAVE_NUMBA, reason="the whole step compiled needs numba (the parts run without it above)")
@pytest.mark.parametrize("name, mode", CASES, ids=[f"{n}-{m}" for n, m in CASES])
@pytest.mark.parametrize("opts", [{}, {"with_sd": False}, {"track_jerk_g_ps3": None},
                                  {"mounting_sd_deg": 0.0, "position_sd_mm": 0.0}],
                         ids=["default", "nosd", "persample", "nopriors"])
def test_step_compiled_equals_numpy(name, mode, opts):
    """``step`` with the kernels and with numpy, in chunks (the state carried across them)."""
    model = MODELS[name]()
    rng = np.random.default_rng(zlib.crc32(f"{name}-{mode}-{sorted(opts)}".encode()))
    meth = _method(model, mode, **opts)
    f, valid = _readings(model, N, rng)
    t = np.arange(N) * 0.01
    res = []
    for enabled in (False, True):
        state = meth.init_state()
        parts = []
        for a, b in ((0, 1), (1, 37), (37, N)):
            if enabled:
                out, state = meth.step(state, t[a:b], f[a:b], valid[a:b])
            else:
                with _jit.jit_disabled():
                    out, state = meth.step(state, t[a:b], f[a:b], valid[a:b])
            parts.append(SimpleNamespace(q_rad=out.q_rad, sd_rad=out.sd_rad, flags=out.joint_flags))
        res.append(parts)
    for p_ref, p_got in zip(*res):
        _compare_outputs(meth, p_got, p_ref, f"{name} {mode} {opts}")


def test_kernels_off_under_jit_disabled(monkeypatch):
    """Under ``jit_disabled()`` no kernel runs (the numpy path is taken)."""
    import accmocap.separate._kernels as K
    model = am.load_model("arm")
    meth = _method(model, "dual")
    f, valid = _readings(model, 20, np.random.default_rng(0))

    def boom(*a, **k):
        raise AssertionError("compiled kernel called under jit_disabled()")
    for name in ("joint_rows", "segment_rows", "iir_rows"):
        monkeypatch.setattr(K, name, boom)
    with _jit.jit_disabled():
        out, _ = meth.step(meth.init_state(), np.arange(20) * 0.01, f, valid)
    assert out.q_rad.shape == (20, model.ndof)


def test_iir_rows_equals_lfilter():
    """The compiled tracking filter gives scipy's lfilter bits: the tracker's own filters, and random
    coefficients with a[0] != 1 and a random state.  An empty input leaves the state as it is (scipy
    1.17 returns an uninitialised state there; _track never filters an empty input)."""
    from scipy.signal import lfilter

    from accmocap.separate._kernels import iir_rows
    from accmocap.separate.tracking import ca_tracker
    rng = np.random.default_rng(5)
    filters = [ca_tracker(dt, sd, 200.0)[:2] for dt, sd in ((0.01, 0.005), (0.002, 0.02))]
    filters.append((rng.normal(size=4), np.r_[1.7, rng.normal(size=3) * 0.3]))
    for b, a in filters:
        for n in (0, 1, N):
            x = rng.normal(size=(n, 3))
            z = rng.normal(size=(len(b) - 1, 3))
            y, zz = np.empty((n, 3)), z.copy()
            iir_rows(np.asarray(b, float), np.asarray(a, float), x, zz, y)
            if n == 0:
                np.testing.assert_array_equal(zz, z)
                continue
            y_ref, z_ref = lfilter(b, a, x, axis=0, zi=z)
            np.testing.assert_array_equal(y, y_ref)
            np.testing.assert_array_equal(zz, z_ref)
