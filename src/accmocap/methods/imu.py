"""The ``imu`` method: each segment's gyroscope-aided "up", joint angles down the chain (causal).

For units with gyroscopes (``<unit>_gx,_gy,_gz``, rad/s).  Per unit, the one-unit inclination filter
(:class:`accmocap.fuse.inclination.InclinationFilter`: the specific force low-passed in a frame that
follows the gyroscope) gives "up" in the unit's frame; those "up" vectors take the place of the raw
readings in the gravity method's chain solver (:class:`accmocap.methods.gravity.GravityMethod`: the
same ``angles/`` kernels, joint axes, limits, branch rules and Jacobian carry of the parent's
uncertainty).  Motion acceleration, which tilts the gravity method, is averaged out by the filter.

Uncertainty (sd):

* **inclination DOFs**: each unit's filtered "up" is given an isotropic error per axis of
  ``sqrt(tilt_sd^2 + (sigma_b tau_acc)^2)``: a floor ``tilt_sd_deg`` (default 1.5 deg: sustained
  accelerations and the low-pass lag, which the filter cannot see) plus the remaining gyroscope bias
  ``sigma_b`` times the filter's time constant (a bias error b turns the filter's inertial frame by
  b t and the low-pass lags that by about b tau), ``sigma_b`` as below; until every unit's bias has
  been learnt at rest the larger value holds for all.  Start-up: the filter starts from the first
  reading (motion acceleration included) and settles as its low-pass does, so
  ``start_tilt_sd_deg * exp(-(t - t_first) / tau_acc_s)`` (default 30 deg) is added per segment whose
  tilt enters the joint (its own and its parent's).  ``tests/test_imu_method.py`` checks the coverage.
* **DOFs about the vertical** (which gravity cannot observe; :func:`accmocap.angles.observability.
  unobservable_dofs`): estimated only for a 1-DOF hinge and only where its start value is given
  (``vertical_start_deg={dof: deg}``; without it the DOF stays NaN, as in the gravity method: its
  absolute value is not observable).  The angle is the start plus the integral of the relative rate
  about the hinge axis, ``q' = a_S . w_S - a_P . w_P`` (``w`` each segment's bias-corrected rate in its
  own frame, ``a`` the axis there; exact for a hinge), with the filter's bias estimate removed.  Its sd
  is ``sqrt(start_sd^2 + (int sigma_b dt)^2 + sigma_w^2 dt T)``: the bias error is taken as constant
  over the run (it grows linearly: ``sigma_b`` = ``bias_sd_dps`` for a unit whose bias has not been
  learnt at rest, ``bias_rest_sd_dps`` after its first rest), plus the white noise
  (``gyro_noise_dps`` per sample).  Where that sd exceeds ``drift_flag_deg`` the joint gets
  ``FLAG_DRIFT``.

A unit's sample that is missing, saturated or flagged is left out (as every method does) and its
filter restarts after the gap (the integrated frame is lost; the learnt bias is kept), with the
start-up sd again; a vertical DOF whose segment (or parent) has no usable unit at a sample is lost
from there (NaN: the rotation during the gap is unknown).

Causal: the state is the filters' states, the previous angles and the vertical DOFs' integrals; a run
split anywhere gives the unsplit run's numbers (``tests/test_imu_method.py``).  Offline,
:meth:`ImuMethod.smooth` (``CapturePipeline(model, method="imu", smooth=True)``, ``capture --method imu
--smooth``) uses both directions: the bias from every rest, the low-pass run forward and backward
(zero phase); ``tests/test_imu_smooth.py``.  ``auto`` picks it only
where every unit of the recording has a gyroscope (:func:`accmocap.capture.methods.default_method`).
"""

from __future__ import annotations

import warnings

import numpy as np

from ..angles.solve import FLAG_DRIFT
from ..errors import ImuMethodError
from ..fuse.inclination import InclinationFilter, InclinationParams
from ..kinematics.forward import joint_rotation
from ..model.body import WORLD, BodyModel
from .gravity import GravityMethod, MethodOutput

__all__ = ["ImuMethod", "ImuMethodError"]



def _arrays(time_s, f_g, omega_radps):
    """``(t (N,), f (N, K, 3), w (N, K, 3))`` as float arrays; no gyroscope readings: one line saying so."""
    if omega_radps is None:
        raise ImuMethodError("the imu method needs gyroscope readings (<unit>_gx,_gy,_gz columns, rad/s); "
                             "this recording has none: use the method 'gravity' (or 'auto')", option="method")
    return np.asarray(time_s, float), np.asarray(f_g, float), np.asarray(omega_radps, float)

class ImuMethod(GravityMethod):
    """Gyroscope-aided inclination per unit + the gravity chain solver; see the module docstring."""

    name = "imu"
    uses_gyro = True
    needs_gyro = True          # auto ranks it only where every unit has a gyroscope
    state_read_only = True

    def __init__(self, model: BodyModel, *, tilt_sd_deg: float = 1.5, rate_sample: str = "interval",
                 vertical_start_deg: dict | None = None, vertical_start_sd_deg: float = 1.0,
                 bias_sd_dps: float = 1.0, bias_rest_sd_dps: float = 0.1, gyro_noise_dps: float = 0.1,
                 drift_flag_deg: float = 5.0, start_tilt_sd_deg: float = 30.0, tau_acc_s: float = 3.0, singular_deg: float = 10.0,
                 warn_unobservable: bool = True, noise_cov_g2: dict | None = None, fusion: str = "measurement"):
        # noise_cov_g2 (the accelerometers' noise) is accepted for the pipeline's contract but not used:
        # the filtered "up" carries the stated tilt_sd_deg instead
        for nm, v in (("tilt_sd_deg", tilt_sd_deg), ("vertical_start_sd_deg", vertical_start_sd_deg),
                      ("bias_sd_dps", bias_sd_dps), ("bias_rest_sd_dps", bias_rest_sd_dps),
                      ("gyro_noise_dps", gyro_noise_dps), ("drift_flag_deg", drift_flag_deg),
                      ("start_tilt_sd_deg", start_tilt_sd_deg), ("tau_acc_s", tau_acc_s)):
            if not (np.isfinite(v) and v >= 0):
                raise ImuMethodError(f"imu method option {nm} must be a finite number >= 0, got {v!r}")
        # the filter's error model: a floor plus the remaining bias times the low-pass time constant
        # (a bias error b turns the inertial frame by b t, the low-pass lags it by about b tau)
        s2 = float(np.radians(tilt_sd_deg)) ** 2 or 1e-12
        s2_raw = s2 + (float(np.radians(bias_sd_dps)) * tau_acc_s) ** 2
        s2_rest = s2 + (float(np.radians(bias_rest_sd_dps)) * tau_acc_s) ** 2
        super().__init__(model, singular_deg=singular_deg, motion_tol_g=np.inf, warn_unobservable=False,
                         noise_cov_g2={u: s2_rest * np.eye(3) for u in model.unit_names}, fusion=fusion,
                         rotation_cutoff_hz=0.0)      # its inputs are filtered "up", not readings in motion
        # the same solver with the error of a unit whose bias is not learnt yet (used until every unit is)
        self._raw = GravityMethod(model, singular_deg=singular_deg, motion_tol_g=np.inf, warn_unobservable=False,
                                  noise_cov_g2={u: s2_raw * np.eye(3) for u in model.unit_names}, fusion=fusion,
                                  rotation_cutoff_hz=0.0)
        self.start_tilt_sd = float(np.radians(start_tilt_sd_deg))
        self.tau_acc = float(tau_acc_s)
        self.filter = InclinationFilter(InclinationParams(tau_acc_s=tau_acc_s, rate_sample=rate_sample))
        self.instant = rate_sample == "instant"
        self.bias_sd = np.radians(bias_sd_dps)
        self.bias_rest_sd = np.radians(bias_rest_sd_dps)
        self.noise_sd = np.radians(gyro_noise_dps)
        self.drift_flag = np.radians(drift_flag_deg)
        self.start_sd = np.radians(vertical_start_sd_deg)
        starts = dict(vertical_start_deg or {})
        unknown = [d for d in starts if d not in model.dof_names]
        if unknown:
            raise ImuMethodError(f"imu method: vertical_start_deg names {unknown}, not DOFs of model "
                                 f"'{model.name}' ({', '.join(model.dof_names)})")
        self._vertical = []      # (dof index, joint index, a_S, a_P, parent units, segment units, start rad)
        not_hinge = []
        for d, start in starts.items():
            if d not in self.unobservable:
                raise ImuMethodError(f"imu method: vertical_start_deg gives '{d}', but gravity observes it "
                                     f"(only DOFs about the vertical take a start: {', '.join(self.unobservable) or 'none'})")
            ji = next(i for i, j in enumerate(model.joints) if d in j.dof_names)
            j = model.joints[ji]
            if j.ndof != 1:
                not_hinge.append(d)
                continue
            a_P = np.asarray(j.axis_vectors[0], float)
            a_S = joint_rotation(j, np.zeros((1, 1)))[0].T @ a_P      # R_PS(q)^T a_P is the same for every q
            par = [] if j.parent == WORLD else self._units_by_seg[j.parent]
            self._vertical.append((model.dof_names.index(d), ji, a_S, a_P, par, self._units_by_seg[j.segment],
                                   float(np.radians(start))))
        if not_hinge:
            raise ImuMethodError(f"imu method: vertical_start_deg gives {not_hinge}, DOFs of multi-DOF joints; "
                                 "only a 1-DOF hinge about the vertical is integrated from the gyroscopes")
        self._integrated = [v[0] for v in self._vertical]
        self._unobs_idx = [i for i in self._unobs_idx if i not in self._integrated]

    def init_state(self) -> dict:
        k = len(self.model.units)
        return {"t_start": [None] * k, "gap": [False] * k, "prev_q": None, "filters": [self.filter.init_state() for _ in range(k)],
                "learnt": [False] * k, "bias_prev": [None] * k,
                "vert": [{"q": s, "drift_sd": 0.0, "noise_var": 0.0, "rate_prev": None, "t_prev": None}
                         for (*_, s) in self._vertical]}

    def step(self, state: dict, time_s, f_g, valid, omega_radps=None):
        t, f, w = _arrays(time_s, f_g, omega_radps)
        ok_all = np.asarray(valid, bool) & np.isfinite(w).all(axis=2) & np.isfinite(f).all(axis=2)
        up, bias, learnt, t_start, filt = self._filter_units(state, t, f, w, ok_all)
        n, k = f.shape[0], f.shape[1]
        s_unit = None
        if n and k:
            with np.errstate(invalid="ignore"):
                s_unit = np.where(np.isnan(t_start), self.start_tilt_sd,
                                  self.start_tilt_sd * np.exp(-(t[:, None] - t_start) / self.tau_acc))
        out, rest = self._finish(state, t, w, ok_all, up, bias, learnt, s_unit)
        return out, dict(filt, **rest)

    def smooth(self, time_s, f_g, valid=None, omega_radps=None) -> MethodOutput:
        """Offline (acausal): per unit, the gyroscope-integrated frame with a bias from both directions
        and the specific force low-passed there forward and backward in time (zero phase), then the
        same chain solver.  ``time_s`` (N,) s, ``f_g`` (N, K, 3) g, ``valid`` (N, K), ``omega_radps``
        (N, K, 3) rad/s in the units' frames.

        1. **bias from the rests, found in both directions**: the causal filter is run forward (as
           :meth:`step`) and on the time-reversed recording (``t -> -t``, rates negated; with
           ``rate_sample="interval"`` the step from ``t[i+1]`` back to ``t[i]`` turns by
           ``-omega[i+1]``) for its rest test only: forward it holds from ``rest_time_s`` into a
           quiet stretch to its end, backward from its start to ``rest_time_s`` before its end, so
           the union is the whole stretch.  The bias over each stretch is the mean rate there (a
           constant bias's least-squares estimate); between rests it is interpolated linearly in
           time (a wandering bias is best known from its nearest measurements), before the first
           and after the last the nearest one holds; with no rest it is zero, as in :meth:`step`.
           (Slow motion that passes the rest test, e.g. a turn's gentle start, biases that mean:
           the detector's limit, as in :meth:`step`.)
        2. **zero-phase low-pass** (:meth:`accmocap.fuse.inclination.InclinationFilter.smooth`): the
           gyroscope less that bias integrated over each run of usable samples, the specific force
           rotated into that frame and low-passed there by the filter's Butterworth forward then
           backward (``filtfilt``, ``tau_acc_s``), rotated back; the same scheme as VQF's offline
           variant (Laidig and Seel 2023).  A gap (missing, saturated, flagged) starts a new run.
        3. **sd**: the causal error model (floor ``tilt_sd_deg``; the bias term of a learnt bias
           wherever the unit has a rest anywhere in the recording) with the start-up term
           ``start_tilt_sd exp(-max(t - t_run_start, t_run_end - t) / tau_acc_s)``: each sample has
           the data on its longer side of the run to settle on (conservative: the zero-phase filter
           has both).  Vertical hinges are integrated forward from their start as in :meth:`step`,
           with this bias.

        Needs the whole recording (``CapturePipeline(..., smooth=True).run``); :meth:`step` is
        unchanged by it."""
        t, f, w = _arrays(time_s, f_g, omega_radps)
        n, k = f.shape[0], f.shape[1]
        valid = np.ones((n, k), bool) if valid is None else np.asarray(valid, bool)
        ok_all = valid & np.isfinite(w).all(axis=2) & np.isfinite(f).all(axis=2)
        state0 = self.init_state()
        rest_f, rest_r = np.zeros((n, k), bool), np.zeros((n, k), bool)
        _, bias_f, _, _, _ = self._filter_units(state0, t, f, w, ok_all, rest_f)
        # the backward pass: reversed time, negated rates (for interval rates the next sample's, except
        # at a run's last sample, where the filter restarts and the rate is not integrated)
        w_src = w
        if not self.instant and n:
            nxt_ok = np.vstack([ok_all[1:], np.zeros((1, k), bool)])
            w_src = np.where(nxt_ok[:, :, None], np.concatenate([w[1:], w[-1:]]), w)
        self._filter_units(self.init_state(), -t[::-1], f[::-1], -w_src[::-1], ok_all[::-1], rest_r)
        bias = bias_f.copy()
        up = np.full((n, k, 3), np.nan)
        s_unit = np.full((n, k), self.start_tilt_sd)
        learnt = np.zeros((n, k), bool)
        for u in range(k):
            # rests: where either pass's rest test held (forward: from rest_time_s into a quiet stretch to
            # its end; backward: the mirror), so their union is the whole quiet stretch; the bias there is
            # the mean rate over the stretch (a constant bias's least-squares estimate), linear between rests
            rest = (rest_f[:, u] | rest_r[::-1, u]) & ok_all[:, u]
            ends = np.flatnonzero(np.diff(np.r_[0, rest.astype(np.int8), 0]))
            if len(ends):             # a rest anywhere: the bias is measured (held before the first, after the last)
                learnt[:, u] = True
                kt, kb = [], []
                for i, j in zip(ends[::2], ends[1::2]):
                    m = w[i:j, u].mean(axis=0)
                    kt += [t[i], t[j - 1]]
                    kb += [m, m]
                kb = np.array(kb)
                bias[:, u] = np.stack([np.interp(t, kt, kb[:, c]) for c in range(3)], axis=1)
            ok = ok_all[:, u]
            edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(np.int8), 0]))
            for i, j in zip(edges[::2], edges[1::2]):       # runs of usable samples
                up[i:j, u] = self.filter.smooth(t[i:j], f[i:j, u], w[i:j, u], bias[i:j, u])
                age = np.maximum(t[i:j] - t[i], t[j - 1] - t[i:j])
                s_unit[i:j, u] = self.start_tilt_sd * np.exp(-age / self.tau_acc)
        out, _ = self._finish(state0, t, w, ok_all, up, bias, learnt, s_unit if (n and k) else None)
        return out

    def _filter_units(self, state: dict, t, f, w, ok_all, rest_out=None):
        """Each unit's inclination filter over its runs of usable samples (a gap restarts it, keeping the
        bias): ``up`` (N, K, 3) unit frames, ``bias`` (N, K, 3) rad/s, ``learnt`` (N, K), ``t_start`` (N, K)
        s (when the unit's filter last started), and the filters' part of the next state.  ``rest_out``:
        an optional (N, K) bool array that receives the filters' rest test."""
        n, k = f.shape[0], f.shape[1]
        up = np.full((n, k, 3), np.nan)
        bias = np.zeros((n, k, 3))
        learnt = np.zeros((n, k), bool)
        filters, lt, bprev = [], [], []
        t_start = np.full((n, k), np.nan)     # when each unit's filter last (re)started, per sample
        starts, gaps = [], []
        for u in range(k):
            st = state["filters"][u]
            ok = ok_all[:, u]
            ts, gap = state["t_start"][u], state["gap"][u]
            b_hold = np.asarray(st["bias_radps"], float)
            i = 0
            while i < n:     # runs of usable samples; a gap (missing, saturated, flagged) restarts the filter
                if not ok[i]:
                    j = i + int(np.argmax(ok[i:])) if ok[i:].any() else n
                    bias[i:j, u] = b_hold
                    gap = True
                    i = j
                    continue
                j = i + int(np.argmax(~ok[i:])) if (~ok[i:]).any() else n
                if gap or ts is None:       # the integrated frame is lost: start again, keeping the bias
                    st = dict(self.filter.init_state(), bias_radps=list(b_hold))
                    ts, gap = float(t[i]), False
                up[i:j, u], bias[i:j, u], st = self.filter.step(st, t[i:j], f[i:j, u], w[i:j, u],
                                                                None if rest_out is None else rest_out[i:j, u])
                b_hold = bias[j - 1, u]
                t_start[i:j, u] = ts
                i = j
            filters.append(st)
            starts.append(ts)
            gaps.append(gap)
            # a unit's bias counts as learnt from the first sample at which the filter changed it (a rest)
            b = bias[:, u]
            ref = np.zeros(3) if state["bias_prev"][u] is None else np.asarray(state["bias_prev"][u])
            changed = np.any(np.diff(np.vstack([ref, b]), axis=0) != 0, axis=1)
            learnt[:, u] = np.logical_or.accumulate(changed | state["learnt"][u])
            lt.append(bool(learnt[-1, u]) if n else state["learnt"][u])
            bprev.append(b[-1].tolist() if n else state["bias_prev"][u])
        return up, bias, learnt, t_start, {"t_start": starts, "gap": gaps, "filters": filters, "learnt": lt,
                                           "bias_prev": bprev}

    def _finish(self, state: dict, t, w, valid, up, bias, learnt, s_unit):
        """The chain solver on the units' "up" (N, K, 3), the sd (bias learnt or not, start-up sd
        ``s_unit`` (N, K) rad per unit), the vertical hinges from the gyroscopes ``w`` less ``bias``:
        ``(MethodOutput, the solver's and hinges' part of the next state)``."""
        n, k = up.shape[0], up.shape[1]
        out, gstate = super().step({"prev_q": state["prev_q"]}, t, up, valid)
        q, sd, flags = out.q_rad, out.sd_rad, out.joint_flags
        if k and not learnt.all():     # the same angles; the larger sd until every unit's bias is learnt
            sd_raw = self._raw.step({"prev_q": state["prev_q"]}, t, up, valid)[0].sd_rad
            sd = np.where(learnt.all(axis=1)[:, None], sd, sd_raw)
        # start-up: a filter starts (and restarts after a gap) from one reading (motion included) and
        # settles with its low-pass (envelope exp(-t / tau_acc)); per segment the best of its units, and a
        # joint's angle takes its own segment's share and its parent's
        if n and k:
            s_seg = {sg: (s_unit[:, ix].min(axis=1) if ix else np.zeros(n)) for sg, ix in self._units_by_seg.items()}
            var = np.zeros((n, self.model.ndof))
            for jt in self.model.joints:
                v = s_seg[jt.segment] ** 2 + (0.0 if jt.parent == WORLD else s_seg[jt.parent] ** 2)
                var[:, jt.dof_slice] = v[:, None]
            sd = np.sqrt(sd ** 2 + var)
        vert = []
        for (di, ji, a_S, a_P, par, seg, _), vs in zip(self._vertical, state["vert"]):
            w_c = np.where(valid[:, :, None], w - bias, np.nan)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)      # a segment with no usable unit: NaN
                rate_S = np.nanmean(np.einsum("kij,nkj->nki", self._R_su[seg], w_c[:, seg]), axis=1) @ a_S
                rate_P = (np.nanmean(np.einsum("kij,nkj->nki", self._R_su[par], w_c[:, par]), axis=1) @ a_P
                          if par else np.zeros(n))
            rate = rate_S - rate_P      # NaN from a sample with no usable unit on: the angle is lost from there
            sb_S = np.where(learnt[:, seg], self.bias_rest_sd, self.bias_sd).mean(axis=1) / np.sqrt(len(seg))
            sb_P = (np.where(learnt[:, par], self.bias_rest_sd, self.bias_sd).mean(axis=1) / np.sqrt(len(par))
                    if par else np.zeros(n))
            sb = np.sqrt(sb_S ** 2 + sb_P ** 2)
            t_prev = np.r_[vs["t_prev"] if vs["t_prev"] is not None else t[0] if n else 0.0, t[:-1]]
            dt = t - t_prev
            if self.instant:     # the rate at instants: trapezoid over each step
                r_prev = np.r_[vs["rate_prev"] if vs["rate_prev"] is not None else (rate[0] if n else 0.0), rate[:-1]]
                inc = 0.5 * (rate + r_prev) * dt
            else:                # the sample is the mean rate over the step ending at it
                inc = rate * dt
            qv = vs["q"] + np.cumsum(inc)
            drift = vs["drift_sd"] + np.cumsum(sb * dt)
            nvar = vs["noise_var"] + np.cumsum((self.noise_sd * dt) ** 2 * (1.0 + (1.0 if par else 0.0)))
            s = np.sqrt(self.start_sd ** 2 + drift ** 2 + nvar)
            q[:, di] = qv
            sd[:, di] = s
            flags[:, ji] |= np.where(s > self.drift_flag, FLAG_DRIFT, 0)
            vert.append({"q": float(qv[-1]) if n else vs["q"], "drift_sd": float(drift[-1]) if n else vs["drift_sd"],
                         "noise_var": float(nvar[-1]) if n else vs["noise_var"],
                         "rate_prev": float(rate[-1]) if n else vs["rate_prev"],
                         "t_prev": float(t[-1]) if n else vs["t_prev"]})
        return MethodOutput(q, sd, flags), {"prev_q": gstate["prev_q"], "vert": vert}
