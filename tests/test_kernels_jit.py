"""The compiled kernels (accmocap.fuse._kernels, numba) against their numpy twins, the reference:
fuse_segment (measurement fusion) on random joints and inputs, and the gravity method's pass down
the chain on the body models, chunked.

Tolerance: 1e-12, relative to max(1, the largest entry of the sample's quantity).  The two paths do
the same float64 operations, a few in another order (a sum of three products, libm's atan2 beside
numpy's), so they differ by a few roundoffs, ~1e-16; 1e-12 leaves room for the conditioning away
from a singular pose (sin 10 deg).  At a singular pose (FLAG_SINGULAR) the regularised Jacobian is
~1e6 and the branch sign there is decided by a roundoff (c3 ~ 0), so the reference vector's
covariance passed to the children (``cov_u_seg``) is not a stable number on either path: it is
compared away from those samples only; the angles' covariance there to SINGULAR_TOL (below); the
angles and the flags everywhere.  Flags, unit counts and NaN patterns must be equal.

Without numba the kernel still runs as plain Python (``accmocap._jit.njit`` returns the function):
the tests then call it directly on fewer samples, so its logic is tested in the core-only CI too.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
import zlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import accmocap as am
from accmocap import _jit
from accmocap.angles.solve import held_dof
from accmocap.flags import Flag
from accmocap.fuse.fusion import _fuse_segment_compiled, fuse_segment
from accmocap.methods.gravity import GravityMethod
from accmocap.model.body import BodyModel

UP = np.array([0.0, 1.0, 0.0])
N = 240 if _jit.HAVE_NUMBA else 40
TOL = 1e-12
SINGULAR_TOL = 1e-6
"""The angles' covariance at a singular pose: the gains there grow as 1/|u_perp|^2 (up to 1/reg,
then the cap), so a roundoff of the input reaches the variance amplified by as much; 1e-6 is that
amplification at |u_perp| ~ 1e-5 on a 1e-16 roundoff, with room."""


def _framed_joints(rng):
    out = []
    for nd in (1, 2, 3):
        B = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
        F = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
        m = BodyModel.build(f"f{nd}", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0],
                                        "axes": [B[:, k].tolist() for k in range(nd)],
                                        "frame_rotation": F.tolist()}], [])
        out.append((f"framed{nd}", m.joints[0]))
    return out


def _joints():
    out = []
    for name in ("arm", "fullbody", "link2dof", "pendulum"):
        seen = set()
        for j in am.load_model(name).joints:
            if (j.axes, j.limits_rad is None) not in seen:        # one joint of each kind per model
                seen.add((j.axes, j.limits_rad is None))
                out.append((f"{name}:{j.name}", j))
    return out + _framed_joints(np.random.default_rng(0))


JOINTS = _joints()


def _close(x, y, n, mask=None, what="", tol=TOL):
    x, y = np.asarray(x, float), np.asarray(y, float)
    assert x.shape == y.shape, what
    assert np.array_equal(np.isnan(x), np.isnan(y)), what
    scale = np.maximum(1.0, np.nanmax(np.abs(y).reshape(n, -1), axis=1, initial=0.0))
    err = np.nanmax(np.abs(x - y).reshape(n, -1), axis=1, initial=0.0) / scale
    if mask is not None:
        err = err[mask]
    assert err.size == 0 or err.max() <= tol, (what, float(err.max()))


def _inputs(joint, k, case, rng):
    """Random parent vectors (exactly 'up' in case 0, with a covariance otherwise), readings with NaN
    and invalid units (some samples with none valid), exact singular poses, a previous frame."""
    n = N
    uP = np.tile(UP, (n, 1)) if case == 0 else rng.normal(size=(n, 3))
    v = rng.normal(size=(n, k, 3))
    v[:8] = joint.axis_vectors[-1] if joint.ndof < 3 else joint.axis_vectors[1]   # readings along an axis
    v[rng.uniform(size=(n, k)) < 0.05] = np.nan
    valid = rng.uniform(size=(n, k)) > 0.1
    valid[8:12] = False                                                           # no unit at all
    A = rng.normal(size=(k, 3, 3)) * 0.01
    Q = A @ np.swapaxes(A, 1, 2) + 1e-5 * np.eye(3)
    CP = None
    if case > 0:
        B = rng.normal(size=(n, 3, 3)) * 0.05
        CP = B @ np.swapaxes(B, 1, 2)
    ex = rng.uniform(0, 1e-3, n) if case == 2 else None
    prev = rng.uniform(-1, 1, joint.ndof) if case == 1 else None
    fixed = [0] if (case == 2 and joint.ndof >= 2) else []
    return uP, v, Q, valid, prev, dict(cov_u_parent=CP, hold=held_dof(joint, UP), fixed_dofs=fixed, extra_var_g2=ex)


@pytest.mark.parametrize("label, joint", JOINTS, ids=[j[0] for j in JOINTS])
def test_fuse_segment_compiled_equals_numpy(label, joint):
    rng = np.random.default_rng(zlib.crc32(label.encode()))
    for k in (1, 2, 3):
        for case in range(3):
            uP, v, Q, valid, prev, kw = _inputs(joint, k, case, rng)
            with _jit.jit_disabled():
                ref = fuse_segment(joint, uP, v, Q, valid, prev, **kw)
            got = _fuse_segment_compiled(joint, uP, np.ascontiguousarray(v), Q, valid, prev, kw["cov_u_parent"],
                                         kw["hold"], 10.0, tuple(kw["fixed_dofs"]), True, kw["extra_var_g2"])
            n = len(uP)
            tag = f"{label} k={k} case={case}"
            np.testing.assert_array_equal(got.flags, ref.flags, err_msg=tag)
            np.testing.assert_array_equal(got.n_units, ref.n_units, err_msg=tag)
            for name in ("q_rad", "norm_g", "u_seg"):
                _close(getattr(got, name), getattr(ref, name), n, what=f"{tag} {name}")
            steady = (ref.flags & Flag.SINGULAR) == 0
            _close(got.cov_rad2, ref.cov_rad2, n, steady, what=f"{tag} cov_rad2")
            _close(got.cov_rad2, ref.cov_rad2, n, ~steady, what=f"{tag} cov_rad2 (singular)", tol=SINGULAR_TOL)
            _close(got.cov_u_seg, ref.cov_u_seg, n, steady, what=f"{tag} cov_u_seg")
            if _jit.jit_enabled():      # the public function takes the compiled path
                pub = fuse_segment(joint, uP, v, Q, valid, prev, **kw)
                np.testing.assert_array_equal(pub.q_rad, got.q_rad)


def _random_readings(model, n, rng):
    f = rng.normal(size=(n, len(model.units), 3)) * 0.3
    f[..., 1] += 1.0
    f[rng.uniform(size=f.shape[:2]) < 0.03] = np.nan
    f[5:9] = np.nan                                      # every unit missing: held angles
    valid = rng.uniform(size=f.shape[:2]) > 0.05
    return np.arange(n) / 100.0, f, valid


@pytest.mark.parametrize("name, options", [("arm", {}), ("fullbody", {}), ("arm", {"motion_tau_s": 0.0,
                                                                                      "mounting_sd_deg": 0.0}),
                                           ("pendulum", {"singular_deg": 30.0})])
def test_gravity_chain_compiled_equals_numpy(name, options):
    """The whole method, chunk by chunk (a split anywhere gives the same output, the state carried):
    angles, sd, flags and the state of the last frame."""
    model = am.load_model(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meth = GravityMethod(model, **options)
    assert meth._chain is not None
    n = 3 * N
    t, f, valid = _random_readings(model, n, np.random.default_rng(7))
    cuts = [(0, N), (N, N + 1), (N + 1, n)]
    outs = []
    for compiled in (True, False):
        state, res = meth.init_state(), []
        for a, b in cuts:
            if compiled:
                out, state = meth._step_compiled(state, t[a:b], f[a:b], valid[a:b])
            else:
                with _jit.jit_disabled():
                    out, state = meth.step(state, t[a:b], f[a:b], valid[a:b])
            res.append(out)
        outs.append((np.concatenate([r.q_rad for r in res]), np.concatenate([r.sd_rad for r in res]),
                     np.concatenate([r.joint_flags for r in res]), state))
    (q1, s1, f1, st1), (q2, s2, f2, st2) = outs
    np.testing.assert_array_equal(f1, f2)
    assert (f2 & Flag.NO_DATA).any() and (f2 & Flag.UNIT_EXCLUDED).any()
    _close(q1, q2, n, what="q")
    _close(s1, s2, n, what="sd")
    _close(st1["prev_q"][None], st2["prev_q"][None], 1, what="state")
    # the motion variance is compiled too (methods/_motion_kernel.py): its filters' states agree to 1e-12
    # of their scale (tests/test_motion_kernel.py)
    for key in ("motion_mean", "motion_w", "motion_t"):
        _same_state(st1[key], st2[key], key, rtol=1e-12)


def _same_state(a, b, key, rtol=0.0):
    """Two states (numbers, arrays, dicts of them, None) equal to ``rtol`` (of each array's largest entry
    where it has entries near 0)."""
    if isinstance(a, dict) or isinstance(b, dict):
        assert isinstance(a, dict) and isinstance(b, dict) and a.keys() == b.keys(), key
        for k in a:
            _same_state(a[k], b[k], f"{key}.{k}", rtol)
        return
    if a is None or b is None:
        assert a is None and b is None, key
        return
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert np.allclose(a, b, rtol=rtol, atol=rtol * float(np.abs(a).max(initial=0.0))), key


def test_capture_is_the_same_either_way():
    """Through the public API (unit status, noise estimate, method, table) on a simulated recording."""
    model = am.load_model("arm")
    sim = am.simulate(model, am.make_motion("arm-swing", model), duration_s=N / 100.0, errors=am.REALISTIC, seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = am.capture(model, sim.recording, method="gravity")
        with _jit.jit_disabled():
            b = am.capture(model, sim.recording, method="gravity")
    n = len(b.angles.q_rad)
    _close(a.angles.q_rad, b.angles.q_rad, n, what="q")
    _close(a.angles.sd_rad, b.angles.sd_rad, n, what="sd")
    for c in b.angles.extra:
        np.testing.assert_array_equal(a.angles.extra[c], b.angles.extra[c], err_msg=c)


def test_without_numba_the_numpy_path_runs():
    """The core-only install: numba absent, HAVE_NUMBA False, the gravity method on its numpy path."""
    code = ("import sys; sys.modules['numba'] = None\n"
            "import warnings, numpy as np, accmocap as am\n"
            "from accmocap import _jit\n"
            "assert not _jit.HAVE_NUMBA and not _jit.jit_enabled()\n"
            "m = am.load_model('pendulum')\n"
            "sim = am.simulate(m, am.make_motion('pendulum', m), duration_s=1.0, seed=0)\n"
            "warnings.simplefilter('ignore')\n"
            "r = am.capture(m, sim.recording, method='gravity')\n"
            "assert np.isfinite(r.angles.q_rad).all()\n"
            "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
