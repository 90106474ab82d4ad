"""The gravity method's motion variance, compiled (methods/_motion_kernel.py) against its numpy
reference (GravityMethod._motion_var with the compiled path off): the same per-joint variances and
the same carried state, chunk by chunk, on random readings with invalid and non-finite samples.
Tolerance 1e-12 relative: the two sum the same terms in a different order (sosfilt and lfilter
against plain loops), a few ulp apart; 1e-12 is far below any variance the method can resolve."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import accmocap as am
from accmocap import _jit
from accmocap.methods.gravity import GravityMethod
from accmocap.model.body import BodyModel

pytestmark = pytest.mark.skipif(not _jit.HAVE_NUMBA, reason="numba is not installed (the extra 'fast')")


def _rotated_arm():
    """Two segments, units rotated on them (R_segment_unit not identity), a 2-DOF root and a hinge."""
    R = Rotation.from_rotvec([[0.3, -0.2, 0.5], [0.0, 1.0, 0.2], [-0.4, 0.1, 0.0]]).as_matrix()
    joints = [dict(name="sh", parent="world", segment="ua", origin=[0, 0, 0], axes="zx",
                   limits=[[-60, 180], [-90, 90]]),
              dict(name="el", parent="ua", segment="fa", origin=[0, -0.3, 0], axes="z", limits=[[-10, 190]])]
    units = [dict(name="a", segment="ua", position=[0, -0.1, 0.02], rotation=R[0].tolist()),
             dict(name="b", segment="ua", position=[0.01, -0.25, 0], rotation=R[1].tolist()),
             dict(name="c", segment="fa", position=[0, -0.12, 0], rotation=R[2].tolist())]
    return BodyModel.build("rot", joints, units)


def _readings(model, n, seed):
    rng = np.random.default_rng(seed)
    k = len(model.units)
    f = rng.normal(size=(n, k, 3)) * 0.3 + np.array([0.0, -1.0, 0.0])
    f += np.sin(np.arange(n) / 7.0)[:, None, None] * 0.2         # a slow swing, so the direction turns
    valid = rng.random((n, k)) > 0.1
    f[rng.random((n, k)) < 0.02] = np.nan                          # non-finite samples too
    return np.arange(n) * 0.01, f, valid


def _same(a, b, key):
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), key
        for kk in a:
            _same(a[kk], b[kk], f"{key}.{kk}")
        return
    if a is None or b is None:
        assert a is None and b is None, key
        return
    a, b = np.asarray(a, float), np.asarray(b, float)
    # the filters' internal states cancel towards 0 in places: there the scale is the state's largest entry
    np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * float(np.abs(a).max(initial=0.0)), err_msg=key)


@pytest.mark.parametrize("which", ["arm", "fullbody", "rotated"])
@pytest.mark.parametrize("options", [{}, {"rotation_cutoff_hz": 0.0}, {"mounting_sd_deg": 0.0}])
def test_motion_var_compiled_equals_numpy(which, options):
    model = _rotated_arm() if which == "rotated" else am.load_model(which)
    meth = GravityMethod(model, warn_unobservable=False, **options)
    t, f, valid = _readings(model, 400, seed=len(which))
    cuts = [0, 1, 2, 40, 41, 250, 400]          # a one-frame first chunk (no time step yet), then others
    states = {}
    for mode in ("numpy", "compiled"):
        st = meth.init_state()
        outs = []
        for a, b in zip(cuts[:-1], cuts[1:]):
            if mode == "numpy":
                with _jit.jit_disabled():
                    var, ms = meth._motion_var(st, t[a:b], f[a:b], valid[a:b])
            else:
                var, ms = meth._motion_var(st, t[a:b], f[a:b], valid[a:b])
            st = dict(st, motion_mean=ms[0], motion_w=ms[1], motion_t=ms[2])
            outs.append(var)
        states[mode] = (np.concatenate(outs, axis=1), st)
    (v0, s0), (v1, s1) = states["numpy"], states["compiled"]
    assert np.isfinite(v0).all() and (v0 > 0).any()
    np.testing.assert_allclose(v1, v0, rtol=1e-12, atol=1e-300)
    for key in ("motion_mean", "motion_w", "motion_t"):
        _same(s0[key], s1[key], key)
