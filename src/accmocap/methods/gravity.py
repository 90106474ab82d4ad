"""The gravity-only method: each segment's tilt from its fused units, joint angles down the chain,
each with its standard deviation.

Readings are treated as gravity alone (seed eq. 2, ``theta ~ theta_g``).  For each segment the
units' readings are rotated into the segment frame and fused by inverse covariance
(:func:`accmocap.fuse.fuse_segment`; seed eq. 12-19), then each joint is solved from "up" seen in the
parent frame (from the parent's estimated angles, as the seed's eq. 49-51 carry a vector from the
parent) and in the segment frame.  The parent's uncertainty is carried to the child through the
Jacobian ``J_P``, so ``sd_rad`` of a child includes its parent's.

Options: ``noise_cov_g2`` (unit name -> (3, 3) covariance of its reading in g^2, unit frame; None:
the default :data:`accmocap.fuse.DEFAULT_NOISE_SD_MG` per axis), ``fusion`` ("measurement" or
"information", default :data:`accmocap.fuse.DEFAULT_MODE`), ``motion_tau_s``, ``mounting_sd_deg``,
``rotation_cutoff_hz``, ``dtype``.

Precision (``dtype``).  ``"float64"`` (the default) or ``"float32"``: with float32 the readings are
taken as float32 (rounded once, on the way in) and the angles and sd come out as float32 arrays
(half the memory in and out); the arithmetic in between stays float64 in both paths, the compiled
kernel and the numpy reference (``docs/fusion.md``, "float32": why, what it costs in accuracy, and
that it does not make the kernel faster).  Flags and the state (the last angles, the causal means
and the filters' states) stay as they are with float64, so a float32 stream chunked any way gives
what one call gives.

Motion in the sd.  A reading in motion is gravity plus the unit's own acceleration ``a`` (in g), and
``a`` tilts the estimated "up" by about ``|a_perp|`` rad; the noise covariance alone does not know
it, and an sd from noise alone covered 23 % of the errors on the trust family.  The part of ``a``
along gravity shows in the reading's norm, ``|f| - 1``; taking the motion as isotropic (the same
variance on each axis), the method estimates that variance per segment as a causal exponential mean
(time constant ``motion_tau_s``) of ``(|f_k| - 1)^2`` over the segment's valid units, less the
noise's own share (the mean of the units' per-axis noise variances), and adds it to every axis of
the fused reading's covariance, so it reaches each angle and, down the chain, the children.  A
frame whose ``(|f| - 1)^2`` exceeds the chi-square 99.9 % level of the noise enters at once (the mean
follows it up without lag).  The mean starts at the first frame's value and its weight is fixed by
the first time step, so one frame at a time gives what one call gives.  ``motion_tau_s=0``: sd from
noise alone (the behaviour before).

Rotation in the sd.  ``|f| - 1`` does not see an acceleration across gravity, and the tangential
acceleration ``alpha x L`` of a segment swung about a horizontal axis lies there (a hinge in fast
motion: the largest errors on the trust family).  So each segment's reading direction (its units'
mean reading in the segment frame, normalised) is differentiated twice through a causal Butterworth
low-pass (order :data:`ROTATION_ORDER`, ``rotation_cutoff_hz``, default :data:`ROTATION_CUTOFF_HZ`; the
low-pass keeps noise and soft-tissue wobble out), which gives the segment's angular acceleration
across "up", ``|alpha|^2``, less the noise's share (the filter's white-noise gain times the fused
reading's noise variance on the two axes across the direction).  ``|alpha|^2 L^2`` (``L``: the
distance from the joint centre to the mean position of the segment's units, in g) enters the same
causal mean as ``(|f| - 1)^2``: all of it for a hinge (the one axis its angle reads), half for a joint
of 2-3 DOF (two axes across gravity).  The segments above are left to their own terms (their error
reaches the child through ``J_P``).  Limits: where the tangential acceleration tilts the reading
with the segment (a swing near ``w^2 L = g``) the direction hardly turns and the term under-reads; the
low-pass lags fast motion (about 0.2 s at 2 Hz) and rings for about half a second after a jump.
``rotation_cutoff_hz=0`` leaves the term out (the ``imu`` method, whose inputs are filtered "up").
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from .._jit import jit_enabled
from ..errors import MethodError, ObservabilityWarning, warn
from ..fuse.fusion import (DEFAULT_MODE, MAX_TABLE_UNITS, check_mode, fuse_segment, group_table, packed_plan,
                           segment_noise_cov)
from ..fuse.noise import resolve_noise_cov
from ..model.body import WORLD, BodyModel
from ..angles.observability import unobservable_dofs
from ..angles.solve import FLAG_MOTION, held_dof

__all__ = ["GravityMethod", "MethodOutput", "rotate_units", "MOTION_TAU_S", "DTYPES"]

DTYPES = ("float64", "float32")
"""The precisions of the gravity method's inputs and outputs (``GravityMethod(dtype=...)``)."""

MOTION_TAU_S = 0.25
MOUNTING_SD_DEG = 2.0
"""Default sd (deg) of each unit's residual mounting error (a rotation of the unit on its segment that
the calibration did not remove); it tilts the unit's "up" by as much, at rest too."""
"""Default time constant (s) of the causal mean of the motion variance (see the module docstring)."""
ROTATION_CUTOFF_HZ = 2.0
ROTATION_ORDER = 4
"""Default cut-off (Hz) and order of the causal low-pass (Butterworth) through which each segment's
reading direction is differentiated twice for the rotational term of the sd (module docstring);
0 leaves the term out."""
G0_MPS2 = 9.80665
GATE_999 = 10.83
"""Chi-square 99.9 % level of one degree of freedom: a frame's ``(|f| - 1)^2`` above this many noise
variances enters the motion variance at once."""


def _lever_arms(model: BodyModel) -> np.ndarray:
    """Per joint (index in ``model.joints``): the lever arm (m) over which its segment's angular
    acceleration moves the segment's units: the distance from the joint centre (the segment frame's
    origin) to the mean position of the segment's units (whose mean reading the fused one is, near
    enough).  The acceleration the segments above add is left to them: it moves the parent's units
    too, and the parent's error already reaches the child through ``C_P``."""
    out = []
    for j in model.joints:
        units = model.units_on(j.segment)
        out.append(float(np.linalg.norm(np.mean([u.position_m for u in units], axis=0))) if units else 0.0)
    return np.array(out)


@functools.lru_cache(maxsize=64)
def _rotation_filter(dt_s: float, cutoff_hz: float):
    """``(sos, zi_unit, gain2)``: the causal Butterworth low-pass (order :data:`ROTATION_ORDER`) at
    ``cutoff_hz`` followed by the second difference (per sample: divide by ``dt_s^2``), as second-order
    sections; the sections' state for a signal constant at 1 (zero output); and its white-noise gain
    ``sum h_k^2``."""
    from scipy.signal import butter, sosfilt, sosfilt_zi
    wn = min(2.0 * cutoff_hz * dt_s, 0.99)                # a cut-off at or above Nyquist: just below it
    sos = np.vstack([butter(ROTATION_ORDER, wn, output="sos"), [[1.0, -2.0, 1.0, 1.0, 0.0, 0.0]]])
    zi = sosfilt_zi(sos)
    h = sosfilt(sos, np.r_[1.0, np.zeros(int(40.0 / max(wn, 1e-3)) + 200)])
    out = (sos, zi, float(np.sum(h * h)))
    return out


def _hold_last(d: np.ndarray, good: np.ndarray, prev) -> np.ndarray:
    """Rows not ``good`` take the last good row before them (or ``prev``, or the first good row, or
    zeros)."""
    if good.all():
        return d
    n = len(d)
    idx = np.where(good, np.arange(n), -1)
    np.maximum.accumulate(idx, out=idx)
    if prev is None:
        prev = d[int(np.argmax(good))] if good.any() else np.zeros(3)
    return np.where((idx >= 0)[:, None], d[np.maximum(idx, 0)], prev)


def rotate_units(R: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``R_k f_k`` for every unit: R (K, 3, 3), f (N, K, 3) -> (N, K, 3).  A non-finite or huge
    reading (a unit the status leaves out) rotates to NaN/inf without a warning; it is never used."""
    with np.errstate(invalid="ignore", over="ignore"):
        return np.matmul(R, np.asarray(f, float)[..., None])[..., 0]


def _all_identity(R: np.ndarray) -> bool:
    return bool(np.array_equal(R, np.broadcast_to(np.eye(3), R.shape)))


# placeholders for the compiled chain's one-joint inputs and outputs (not used by the chain)
_NO_UP = np.zeros((1, 3))
_NO_UP.flags.writeable = False
_NO_CP = np.zeros((1, 3, 3))
_NO_CP.flags.writeable = False
_OUT_U = np.zeros((1, 3))
_OUT_CU = np.zeros((1, 3, 3))
_NO_V = np.zeros((1, 1, 1))
_NO_I = np.zeros(1, np.int64)
_NO_F = np.zeros(1)


class JointStep(NamedTuple):
    """What :meth:`GravityMethod.step` needs of one joint, worked out once at construction."""

    index: int                  # the joint's position in model.joints
    joint: object               # the Joint
    is_root: bool               # its parent is the world
    parent: str                 # parent segment
    segment: str
    dofs: slice                 # its columns in q
    units: object               # the segment's units (a slice where consecutive, else a list of indices)
    Q_seg: np.ndarray           # (K, 3, 3) their reading covariances in the segment frame, g^2
    hold: int | None            # held DOF of a 3-DOF joint
    fixed: list                 # DOFs (within the joint) gravity cannot observe
    has_children: bool          # whether its segment's reference vector is needed below


class MethodOutput:
    """One chunk's result of a capture method.

    q_rad (N, D) radians (NaN for DOFs the method cannot observe); sd_rad (N, D) radians or None
    (NaN where q is NaN); joint_flags (N, J) int bit fields (``accmocap.angles.FLAG_*``), J = number
    of joints.  translation_m, translation_sd_m: (N, 3 F) a free root's translation and its sd
    (metres, world frame, columns ``model.translation_names``) where the method estimates it, else
    None (the capture output then has NaN there; the closed-form methods never estimate it).
    """

    __slots__ = ("q_rad", "sd_rad", "joint_flags", "translation_m", "translation_sd_m")

    def __init__(self, q_rad, sd_rad, joint_flags, translation_m=None, translation_sd_m=None):
        self.q_rad, self.sd_rad, self.joint_flags = q_rad, sd_rad, joint_flags
        self.translation_m, self.translation_sd_m = translation_m, translation_sd_m


class GravityMethod:
    """Joint angles and their sd from gravity alone.  State: the previous frame's angles (branches)."""

    name = "gravity"
    state_read_only = True   # step() never changes the state it is given (the pipeline need not copy it)

    def __init__(self, model: BodyModel, *, singular_deg: float = 10.0, motion_tol_g: float = 0.1,
                 warn_unobservable: bool = True, noise_cov_g2: dict | None = None, fusion: str = DEFAULT_MODE,
                 motion_tau_s: float = MOTION_TAU_S, mounting_sd_deg: float = MOUNTING_SD_DEG,
                 rotation_cutoff_hz: float = ROTATION_CUTOFF_HZ, dtype: str = "float64"):
        self.model = model
        name = np.dtype(dtype).name if isinstance(dtype, type) or isinstance(dtype, np.dtype) else dtype
        if name not in DTYPES:
            raise MethodError(f"dtype must be one of {', '.join(DTYPES)} (the precision of the readings taken "
                              f"and of the angles and sd returned), got {dtype!r}", option="dtype")
        self.dtype = name
        self._f32 = name == "float32"
        self.rotation_cutoff_hz = float(rotation_cutoff_hz)
        if not (self.rotation_cutoff_hz >= 0 and np.isfinite(self.rotation_cutoff_hz)):
            raise MethodError(f"rotation_cutoff_hz must be a finite number >= 0 (Hz), got {rotation_cutoff_hz!r}",
                              option="rotation_cutoff_hz")
        self.mounting_sd_deg = float(mounting_sd_deg)
        if not (self.mounting_sd_deg >= 0 and np.isfinite(self.mounting_sd_deg)):
            raise MethodError(f"mounting_sd_deg must be a finite number >= 0 (degrees), got {mounting_sd_deg!r}",
                              option="mounting_sd_deg")
        self._mount_var = math.sin(math.radians(self.mounting_sd_deg)) ** 2
        self.motion_tau_s = float(motion_tau_s)
        if not (self.motion_tau_s >= 0 and np.isfinite(self.motion_tau_s)):
            raise MethodError(f"motion_tau_s must be a finite number >= 0 (seconds), got {motion_tau_s!r}",
                              option="motion_tau_s")
        self.singular_deg = float(singular_deg)
        self.motion_tol_g = float(motion_tol_g)
        self.fusion = check_mode(fusion)
        self.unobservable = unobservable_dofs(model)
        if warn_unobservable and self.unobservable:
            warn("gravity cannot observe " + "; ".join(f"{d} ({why})" for d, why in self.unobservable.items())
                 + ": these are reported as NaN, not estimated", ObservabilityWarning)
        self._unobs_idx = [model.dof_names.index(d) for d in self.unobservable]
        self._units_by_seg = {s: [u.index for u in model.units_on(s)] for s in model.segments}
        self._R_su = np.stack([u.R_segment_unit for u in model.units]) if model.units else np.zeros((0, 3, 3))
        self._units_square = _all_identity(self._R_su)
        self.noise_cov_g2_units, self.noise_defaulted = resolve_noise_cov(model.unit_names, noise_cov_g2)
        self._Q_seg = segment_noise_cov(self._R_su, self.noise_cov_g2_units) if model.units else np.zeros((0, 3, 3))
        # per segment: its units as a slice where they are consecutive (a view, no copy), and their covariances
        self._unit_sel = {s: (slice(ix[0], ix[-1] + 1) if ix and ix == list(range(ix[0], ix[-1] + 1)) else ix)
                          for s, ix in self._units_by_seg.items()}
        self._Q_by_seg = {s: np.ascontiguousarray(self._Q_seg[ix]) for s, ix in self._units_by_seg.items()}
        up = model.up_world
        self._hold = {j.name: held_dof(j, up) for j in model.joints}
        self._has_children = {j.name: bool(model.children(j)) for j in model.joints}
        self._fixed = {j.name: [k for k, dn in enumerate(j.dof_names) if dn in self.unobservable] for j in model.joints}
        for j in model.joints:
            if not self._units_by_seg[j.segment]:
                raise MethodError(f"segment '{j.segment}' has no units; the gravity method needs at least one "
                                  "unit per segment (method 'model' takes any layout)", option="method")
        self._up = model.up_world
        # each unit's per-axis noise variance (g^2): the share of (|f| - 1)^2 that noise explains
        self._noise_var_unit = (np.trace(self.noise_cov_g2_units, axis1=1, axis2=2) / 3.0
                                if model.units else np.zeros(0))
        self._lever = _lever_arms(model)
        # the share of a tangential acceleration |alpha L|^2 that one axis across "up" takes: a hinge's is
        # all on the one axis its angle reads (alpha along the hinge axis, alpha x L across it and across
        # the segment); a joint of 2-3 DOF tilts about any axis, so half on each of the two across gravity
        self._rot_share = np.array([1.0 if j.ndof == 1 else 0.5 for j in model.joints])
        self._joint_steps = [JointStep(ji, j, j.parent == WORLD, j.parent, j.segment, j.dof_slice,
                                       self._unit_sel[j.segment], self._Q_by_seg[j.segment], self._hold[j.name],
                                       self._fixed[j.name], self._has_children[j.name])
                             for ji, j in enumerate(model.joints)]
        self._chain = self._chain_plan()

    def _chain_plan(self):
        """The constants of the compiled pass down the chain (:func:`accmocap.fuse._kernels.gravity_chain`):
        per joint its plan row, parent, DOF offset, units and fusion table; None where the compiled
        path does not apply (information fusion, or a segment with more than MAX_TABLE_UNITS units)."""
        from ..fuse._kernels import CP_K, CP_NEED_REF, CP_OFFSET, CP_PARENT, CP_T0, CP_U0, NC, ro
        from ..angles._kernels import NF, NI
        if self.fusion != "measurement" or any(len(ix) > MAX_TABLE_UNITS for ix in self._units_by_seg.values()):
            return None
        nj = len(self._joint_steps)
        ipc = np.zeros((nj, NC), np.int64)
        fpc = np.zeros((nj, NF))
        seg_joint = {js.segment: js.index for js in self._joint_steps}
        unit_idx, t0, u0 = [], 0, 0
        for js in self._joint_steps:
            ip, fp = packed_plan(js.joint, js.hold, tuple(js.fixed))
            ipc[js.index, :NI], fpc[js.index] = ip, fp
            ix = self._units_by_seg[js.segment]
            ipc[js.index, CP_PARENT] = -1 if js.is_root else seg_joint[js.parent]
            ipc[js.index, CP_NEED_REF] = int(js.has_children)
            ipc[js.index, CP_OFFSET] = js.dofs.start
            ipc[js.index, CP_K] = len(ix)
            ipc[js.index, CP_U0] = u0
            ipc[js.index, CP_T0] = t0
            unit_idx += ix
            u0 += len(ix)
            t0 += 1 << len(ix)
        W, Qf, lam = group_table([self._Q_by_seg[js.segment] for js in self._joint_steps])
        unobs = np.zeros(self.model.ndof, bool)
        unobs[self._unobs_idx] = True
        return dict(ipc=ro(ipc), fpc=ro(fpc), unit_idx=ro(np.array(unit_idx, np.int64)), W=ro(W), Qf=ro(Qf),
                    lam=ro(lam), R_su=ro(np.array(self._R_su, float)), unobs=ro(unobs),
                    sing_sin=math.sin(math.radians(self.singular_deg)), up=ro(np.array(self._up, float)))

    def init_state(self) -> dict:
        return {"prev_q": None, "motion_mean": None, "motion_w": None, "motion_t": None}

    def _motion_var(self, state, time_s, f_g, valid):
        """Per joint (J, N): the motion variance (g^2 per axis) of its segment, causal (see the module
        docstring), and the state's new ``(motion_mean, motion_w (weight or None), motion_t (last
        time))``; ``motion_mean`` is ``{"ema": (J,), "dt": sample interval or None, "zi": the
        rotational low-pass state or None, "d": (J, 3) the last reading directions}``."""
        n = len(time_s)
        nj = len(self._joint_steps)
        if jit_enabled() and n and self.motion_tau_s > 0:      # the same, in one compiled pass
            ms, mean0, start, w, dt = self._mean_setup(state, time_s)
            return self._motion_var_compiled(ms, mean0, start, w, dt, time_s, f_g, valid)
        f_g = np.asarray(f_g, float)        # (float32 readings: float64 arithmetic, as in the kernel)
        with np.errstate(invalid="ignore", over="ignore"):
            e = (np.sqrt(np.einsum("nki,nki->nk", f_g, f_g)) - 1.0) ** 2          # (N, K)
        ok = valid & np.isfinite(e)
        e = np.where(ok, e, 0.0)
        E = np.empty((nj, n))
        NV = np.empty(nj)
        MV = np.empty((nj, n))
        CNT = np.empty((nj, n))
        for js in self._joint_steps:
            ix = self._units_by_seg[js.segment]
            cnt = ok[:, ix].sum(axis=1)
            CNT[js.index] = np.maximum(cnt, 1)
            E[js.index] = e[:, ix].sum(axis=1) / np.maximum(cnt, 1)
            MV[js.index] = self._mount_var / np.maximum(cnt, 1)
            NV[js.index] = self._noise_var_unit[ix].mean()
        if self.motion_tau_s <= 0:
            return MV, (None, None, None)
        ms, mean0, start, w, dt = self._mean_setup(state, time_s)
        if start:
            mean0 = E[:, 0].copy()
        rot_state = {}
        if self.rotation_cutoff_hz > 0:
            R2, rot_state = self._rotation_var(ms, dt, f_g, ok, CNT, NV)
            E = E + R2
        from scipy.signal import lfilter
        M = np.empty((nj, n))
        if start:
            M[:, 0] = mean0
        if n > start:
            M[:, start:], zf = lfilter([w], [1.0, -(1.0 - w)], E[:, start:], axis=1, zi=((1.0 - w) * mean0)[:, None])
            last = M[:, -1].copy()
        else:
            last = mean0
        gate = NV[:, None] * GATE_999
        M = np.maximum(M, np.where(E > gate, E, 0.0))
        var = np.maximum(M - NV[:, None], 0.0) + MV
        return var, (dict(rot_state, ema=last, dt=dt), w, float(time_s[-1]))

    def _mean_setup(self, state, time_s):
        """``(motion state dict, mean before this chunk or None, start, weight, sample interval)`` of the
        causal mean: ``start`` 1 where the first sample only starts it (no mean yet); the weight and the
        interval are fixed by the run's first time step (None until there is one)."""
        ms = state.get("motion_mean")
        ms = ms if isinstance(ms, dict) else ({} if ms is None else {"ema": ms})   # (J,) alone: a state of before
        mean0, w, t_last = ms.get("ema"), state.get("motion_w"), state.get("motion_t")
        dt = ms.get("dt")
        start = 1 if mean0 is None else 0
        if dt is None:
            t0 = t_last if t_last is not None else time_s[0]
            later = time_s[start:] if t_last is not None else time_s[1:]
            if len(later):
                dt = float(later[0] - t0)
        if w is None and dt is not None:
            w = 1.0 - math.exp(-dt / self.motion_tau_s) if dt > 0 else 1.0
        return ms, mean0, start, w, dt

    def _motion_var_compiled(self, ms, mean0, start, w, dt, time_s, f_g, valid):
        """:meth:`_motion_var` in one compiled pass (``methods/_motion_kernel.py``; the numpy code
        above is the reference, ``tests/test_motion_kernel.py``)."""
        from ._motion_kernel import motion_var_kernel
        nj = len(self._joint_steps)
        n = len(time_s)
        if not hasattr(self, "_seg_ptr"):
            ix = [self._units_by_seg[js.segment] for js in self._joint_steps]
            self._seg_ptr = np.cumsum([0] + [len(i) for i in ix]).astype(np.int64)
            self._seg_idx = np.array([k for i in ix for k in i], dtype=np.int64)
        rot_on = self.rotation_cutoff_hz > 0
        filt_on = dt is not None and dt > 0      # (no time step yet: a first chunk of one frame)
        d_last = ms.get("d")
        has_d = d_last is not None
        zi_in = ms.get("zi")
        if rot_on and filt_on:
            sos, zi_unit, gain2 = _rotation_filter(round(dt, 12), self.rotation_cutoff_hz)
            zi = zi_in
            if zi is None:
                d0 = np.asarray(d_last, float) if has_d else np.ones((nj, 3))   # no direction: set from the first
                zi = zi_unit[:, None, :, None] * d0[None, :, None, :]
            zi = np.ascontiguousarray(zi, float)
        else:
            sos, gain2, zi = np.zeros((0, 6)), 0.0, np.zeros((0, nj, 2, 3))
        m0 = np.zeros(nj) if start else np.ascontiguousarray(mean0, float)
        var = np.empty((nj, n))
        last = np.empty(nj)
        zi_out = np.empty_like(zi)
        d_out = np.empty((nj, 3))
        rot_w = self._rot_share * (self._lever / G0_MPS2) ** 2
        f_in = f_g if f_g.dtype == np.float32 and f_g.flags.c_contiguous else np.ascontiguousarray(f_g, float)
        motion_var_kernel(f_in, np.ascontiguousarray(valid, bool), self._R_su,
                          self._units_square, self._seg_ptr, self._seg_idx, self._noise_var_unit, self._mount_var,
                          m0, int(start), 0.0 if w is None else float(w), GATE_999, rot_on, filt_on,
                          np.ascontiguousarray(sos, float), zi,
                          np.ascontiguousarray(d_last, float) if has_d else np.zeros((nj, 3)), has_d,
                          float(dt) if filt_on else 1.0, float(gain2), rot_w, var, last, zi_out, d_out)
        rot_state = ({"zi": zi_out if filt_on else zi_in, "d": d_out} if rot_on else {})
        return var, (dict(rot_state, ema=last, dt=dt), w, float(time_s[-1]))

    def _rotation_var(self, ms, dt, f_g, ok, CNT, NV):
        """Per joint (J, N): ``(sum_a |alpha_a| L_a / g)^2`` (g^2), the tangential acceleration of the
        segment's units that its own and its ancestors' angular accelerations ``alpha_a`` cause over
        the lever arms ``L_a`` (:func:`_lever_arms`).  ``|alpha_a|`` (rad/s^2) is read from segment
        a's reading direction (its units' mean reading in the segment frame, normalised: "up" as the
        segment sees it, turned by the segment's tilting rotation) differentiated twice through a
        causal 2nd-order Butterworth low-pass (``rotation_cutoff_hz``), less the share of the noise
        (the filter's white-noise gain times the fused reading's noise, on the two axes across the
        direction).  The low-pass keeps wobble and noise out; rotation about the vertical is not seen
        (it does not tilt the segment either).  The filter starts at rest on the first direction,
        whose own output is 0."""
        n = f_g.shape[0]
        nj = len(self._joint_steps)
        f_seg = np.where(ok[..., None], rotate_units(self._R_su, f_g), 0.0) if not self._units_square \
            else np.where(ok[..., None], f_g, 0.0)
        D = np.empty((nj, n, 3))
        d_last = ms.get("d")
        for js in self._joint_steps:
            ix = self._units_by_seg[js.segment]
            u = f_seg[:, ix].sum(axis=1)
            nrm = np.sqrt(np.einsum("ni,ni->n", u, u))
            good = ok[:, ix].any(axis=1) & (nrm > 0.1)
            with np.errstate(invalid="ignore", divide="ignore"):
                d = u / nrm[:, None]
            prev = None if d_last is None else d_last[js.index]
            D[js.index] = _hold_last(d, good, prev)
        first = d_last is None
        d_new = D[:, -1].copy() if n else d_last
        R2 = np.zeros((nj, n))
        zi = ms.get("zi")
        if dt is None or not dt > 0 or n == 0:
            return R2, {"zi": zi, "d": d_new}
        sos, zi_unit, gain2 = _rotation_filter(round(dt, 12), self.rotation_cutoff_hz)
        from scipy.signal import sosfilt
        s0 = 1 if first else 0                                   # the first direction only starts the filter
        if zi is None:
            d0 = D[:, 0] if first else d_last
            zi = zi_unit[:, None, :, None] * d0[None, :, None, :]          # (sections, J, 2, 3)
        if n > s0:
            y, zi = sosfilt(sos, D[:, s0:], axis=1, zi=np.array(zi))   # (sosfilt needs writable arrays)
            A2 = np.einsum("jni,jni->jn", y, y) / dt ** 4 - 2.0 * gain2 / dt ** 4 * (NV[:, None] / CNT[:, s0:])
            A2 = np.maximum(A2, 0.0)
            # |alpha L|^2 on each axis: the share one axis across "up" takes (``_rot_share``)
            R2[:, s0:] = self._rot_share[:, None] * A2 * (self._lever / G0_MPS2)[:, None] ** 2
        return R2, {"zi": zi, "d": d_new}

    def step(self, state: dict, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray):
        if self._f32:       # the readings as float32 (once; float64 arithmetic from them on)
            f_g = np.asarray(f_g, np.float32)
        if self._chain is not None and len(time_s) and jit_enabled():
            return self._step_compiled(state, time_s, f_g, valid)
        model = self.model
        n = len(time_s)
        prev = state["prev_q"]
        q = np.zeros((n, model.ndof))
        sd = np.zeros((n, model.ndof))
        flags = np.zeros((n, len(model.joints)), dtype=np.int64)
        norm_g = np.empty((n, len(model.joints)))
        # each unit's reading in its segment frame (units mounted square to their segment: as they are)
        f_seg = np.asarray(f_g, float) if self._units_square else rotate_units(self._R_su, f_g)
        up_seg: dict[str, tuple] = {}
        motion_state = (state.get("motion_mean"), state.get("motion_w"), state.get("motion_t"))
        mvar = None
        if (self.motion_tau_s > 0 or self._mount_var > 0) and n:
            mvar, motion_state = self._motion_var(state, np.asarray(time_s, float), np.asarray(f_g, float),
                                                  np.asarray(valid, bool))
        for js in self._joint_steps:
            if js.is_root:
                u_P, C_P = np.tile(self._up, (n, 1)), None
            else:
                u_P, C_P = up_seg[js.parent]
            res = fuse_segment(js.joint, u_P, f_seg[:, js.units], js.Q_seg, valid[:, js.units],
                               None if prev is None else prev[js.dofs], cov_u_parent=C_P, mode=self.fusion,
                               hold=js.hold, singular_deg=self.singular_deg, fixed_dofs=js.fixed,
                               need_reference=js.has_children,
                               extra_var_g2=None if mvar is None else mvar[js.index])
            q[:, js.dofs] = res.q_rad
            sd[:, js.dofs] = res.sd_rad
            flags[:, js.index] = res.flags
            norm_g[:, js.index] = res.norm_g
            up_seg[js.segment] = (res.u_seg, res.cov_u_seg)
        # the motion flag from the fused readings' norms (1 g at rest)
        flags |= np.where(np.abs(norm_g - 1.0) > self.motion_tol_g, FLAG_MOTION, 0)
        new_state = {"prev_q": q[-1].copy() if n else (None if prev is None else prev.copy()),
                     "motion_mean": motion_state[0], "motion_w": motion_state[1], "motion_t": motion_state[2]}
        if self._unobs_idx:
            q[:, self._unobs_idx] = np.nan
            sd[:, self._unobs_idx] = np.nan
        if self._f32:       # rounded once, at the end (the state keeps float64)
            q, sd = q.astype(np.float32), sd.astype(np.float32)
        return MethodOutput(q, sd, flags), new_state

    def _step_compiled(self, state, time_s, f_g, valid):
        """:meth:`step` through the compiled pass down the chain: the same numbers as the numpy loop
        over :func:`accmocap.fuse.fuse_segment` (``tests/test_kernels_jit.py``)."""
        from ..fuse._kernels import run_chain
        c = self._chain
        model = self.model
        n = len(time_s)
        out_dtype = np.float32 if self._f32 else np.float64
        f = np.ascontiguousarray(f_g, out_dtype)      # float32: read as such, the kernel's arithmetic float64
        ok = np.ascontiguousarray(valid, bool)
        prev = state["prev_q"]
        motion_state = (state.get("motion_mean"), state.get("motion_w"), state.get("motion_t"))
        mvar = None
        if self.motion_tau_s > 0 or self._mount_var > 0:
            mvar, motion_state = self._motion_var(state, np.asarray(time_s, float), f, ok)
        ex = np.ascontiguousarray(mvar, float) if mvar is not None else np.zeros((1, 1))
        q = np.empty((n, model.ndof), out_dtype)
        sd = np.empty((n, model.ndof), out_dtype)
        flags = np.empty((n, len(model.joints)), dtype=np.int64)
        prev_arr = np.zeros(model.ndof) if prev is None else np.asarray(prev, float)
        last = np.empty((len(model.joints), 3))
        run_chain(c["ipc"], c["fpc"], c["sing_sin"], f, c["R_su"], self._units_square, ok, c["unit_idx"], c["up"],
                   c["W"], c["Qf"], c["lam"], ex, mvar is not None, self.motion_tol_g, prev_arr, prev is not None,
                   c["unobs"], False, _NO_UP, _NO_CP, False, q, sd, flags, _NO_V, _NO_I, _NO_F, _OUT_U, _OUT_CU, last)
        prev_q = np.empty(model.ndof)
        for js in self._joint_steps:
            prev_q[js.dofs] = last[js.index, :js.joint.ndof]
        new_state = {"prev_q": prev_q, "motion_mean": motion_state[0], "motion_w": motion_state[1],
                     "motion_t": motion_state[2]}
        return MethodOutput(q, sd, flags), new_state
