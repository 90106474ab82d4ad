"""Gravity/motion separation along the chain: the ``dual`` and ``rigid`` capture methods (seed eq. 29-51).

For every joint ``j`` (parent segment P, segment S):

* ``u_S``: the specific force at j's centre seen in S, ``f_S(0) = f0_S``, from S's units (eq. 32,
  or the affine fit of three or more units): the joint's acceleration plus gravity, seen in S.
* ``u_P``: the same physical vector seen in P.  For a root joint (fixed base) it is "up"; else it is
  the parent's separated estimate carried to the child's joint centre ``r_j`` (in P),
  ``f_P(r_j) = f0_P + K_P r_j`` (eq. 46-48), which the parent's units give exactly when ``r_j`` lies
  on their line (or in their plane/solid).
* the joint angles follow from that one vector seen in both frames (eq. 49-51), by
  :func:`accmocap.angles.solve_joint` (branches by limits then continuity, flagged).

No joint needs its parent's *angles*: both vectors are measured directly, so an error in a parent
angle does not propagate down the chain, and every joint is solved vectorised over time.

Uncertainty: each estimate is a weighted sum of readings, so its covariance is
``sum_i w_i^2 R_i Sigma_i R_i^T`` (the ``k/(k-1)`` and ``1/(k-1)`` weights of eq. 33-37);
the angle covariance is ``J_P C_P J_P^T + J_S C_S J_S^T`` with the Jacobians of
:func:`accmocap.angles.jacobian.angle_jacobian` (the parent's units enter through ``C_P``).

Speed: where numba is enabled (:mod:`accmocap._jit`) the per-frame work (separation, geometry-prior
variance, tracking filter, the joints) runs in the compiled kernels of
:mod:`accmocap.separate._kernels`; the numpy code here is the reference they are tested against.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import jit_enabled
from ..methods.gravity import MethodOutput
from ..angles.jacobian import angle_jacobian
from ..angles._kernels import pack_plan
from ..angles.observability import unobservable_dofs
from ..angles.solve import FLAG_MOTION, FLAG_NO_DATA, FLAG_UNIT_EXCLUDED, held_dof, joint_plan, solve_joint, sq_norms
from ..errors import AccmocapWarning, ObservabilityWarning, warn
from ..errors import GeometryWarning  # noqa: F401 (defined in errors.py, importable here too)
from ..model.body import WORLD, BodyModel
from .geometry import (TYPICAL_ACCEL_RADPS2, TYPICAL_RATE_RADPS, SeparationError, offset_bias_g,
                       plan_segments)

__all__ = ["SeparationMethod", "GeometryWarning", "separation_applies"]


def separation_applies(model: BodyModel, min_spread_m: float = 0.01, min_units: int = 2) -> bool:
    """True when every segment has at least ``min_units`` units and two of them are at least
    ``min_spread_m`` apart (what separation needs; fewer units leave gravity and motion mixed)."""
    for s in model.segments:
        units = model.units_on(s)
        if len(units) < min_units:
            return False
        P = np.stack([u.position_m for u in units])
        if np.max(np.linalg.norm(P[:, None] - P[None], axis=2)) < min_spread_m:
            return False
    return True


def rigid_applies(model: BodyModel, min_spread_m: float = 0.01) -> bool:
    """``rigid`` differs from ``dual`` only where a segment has three or more units."""
    return separation_applies(model, min_spread_m) and any(len(model.units_on(s)) >= 3 for s in model.segments)


class SeparationMethod:
    """Joint angles from separated gravity plus joint acceleration (seed section V).

    Parameters
    ----------
    model : the body model (units as mounted; calibrated readings expected).
    mode : "dual" (the seed's method: one pair per segment, eq. 29-32) or "rigid" (every unit of a
        segment, affine least squares ``f(p) = f0 + K p``).
    noise_cov_g2 : unit name -> (3, 3) noise covariance in the unit frame, g^2; ``None`` gives
        ``(5 mg)^2 I`` for every unit.  Used for ``sd_rad`` (and to weight units in "rigid").
    with_sd : compute ``sd_rad`` (the angle Jacobian costs most of the time).
    track_jerk_g_ps3 : causal smoothing of the separated vectors before the angles are solved: a
        steady-state constant-acceleration Kalman filter per component (``accmocap.separate.tracking``)
        whose process noise is this jerk, g/s^3, and whose measurement noise is the vector's own sd.
        It has no lag for signals that are quadratic in time.  ``None``: per sample, exactly seed eq. 32
        (more noise: near a singular pose the angle noise is large).
    collinear_tol_mm : warn when a query point is farther than this from the units' line/plane.
    root_tol_g : a root joint (parent "world") is solved with "up" as the parent's vector, which holds
        for a fixed base; samples where the separated root vector's size differs from 1 g by more than
        this are flagged ``MOTION`` (the base accelerates: use the model-based method).  Only the size
        is checked: a horizontal base acceleration a shows as sqrt(1 + a^2), i.e. from about 0.45 g on.
    rate_radps, accel_radps2 : the "typical" motion used to say what an offset costs.
    """

    def __init__(self, model: BodyModel, *, mode: str = "dual", noise_cov_g2: dict | None = None,
                 singular_deg: float = 10.0, min_spread_m: float = 0.01, collinear_tol_mm: float = 2.0,
                 root_tol_g: float = 0.1, with_sd: bool = True, track_jerk_g_ps3: float | None = 200.0, rate_radps: float = TYPICAL_RATE_RADPS,
                 accel_radps2: float = TYPICAL_ACCEL_RADPS2, warn_geometry: bool = True,
                 warn_unobservable: bool = True, mounting_sd_deg: float = 2.0, position_sd_mm: float = 5.0):
        self.model = model
        self.name = mode
        for opt, v in (("mounting_sd_deg", mounting_sd_deg), ("position_sd_mm", position_sd_mm)):
            if not (np.isfinite(v) and v >= 0):
                raise SeparationError(f"{opt} must be a finite number >= 0, got {v!r}", option=opt)
        self._mount_var = float(np.sin(np.radians(mounting_sd_deg)) ** 2)
        self._pos_var_m2 = (float(position_sd_mm) / 1000.0) ** 2
        if noise_cov_g2 is not None:
            unknown = sorted(set(noise_cov_g2) - set(model.unit_names))
            if unknown:
                raise SeparationError(f"noise_cov_g2 names unit(s) {', '.join(unknown)} that model '{model.name}' "
                                      f"does not have (units: {', '.join(model.unit_names)})")
        self.plans = plan_segments(model, mode, noise_cov_g2, min_spread_m)
        bad = [s for s in model.segments if s not in self.plans or self.plans[s].mode == "single"]
        if bad:
            raise SeparationError(
                f"method '{mode}' needs at least two units at least {min_spread_m * 1000:g} mm apart on every "
                f"segment; segment(s) {', '.join(bad)} of model '{model.name}' have fewer. Add a unit or use "
                "method 'gravity' (or 'model')", option="method")
        self.singular_deg = float(singular_deg)
        self.root_tol_g = float(root_tol_g)
        self.with_sd = bool(with_sd)
        if track_jerk_g_ps3 is not None and not (np.isfinite(track_jerk_g_ps3) and track_jerk_g_ps3 > 0):
            raise SeparationError(f"track_jerk_g_ps3 must be a positive number (g/s^3) or None, got {track_jerk_g_ps3!r}")
        self.track_jerk = None if track_jerk_g_ps3 is None else float(track_jerk_g_ps3)
        # u = sum_k w_k R_segment_unit_k f_k for each query and validity pattern, as one (3, 3m) matrix
        # A[c, i, 3k + j] = W_c[k] R_k[i, j] (used row by row by _apply_rows)
        self._A = {}
        for seg, plan in self.plans.items():
            for key, qw in plan.queries.items():
                W = np.asarray(qw.W_by_pattern, float)                       # (P, m)
                A = W[:, :, None, None] * plan.R_segment_unit[None]           # (P, m, 3, 3): c, k, i, j
                self._A[(seg, key)] = np.ascontiguousarray(
                    A.transpose(0, 2, 1, 3).reshape(len(W), 3, 3 * plan.m))
        up = model.up_world
        self._hold = {j.name: held_dof(j, up) for j in model.joints}
        # the constants of the compiled kernels (accmocap.separate._kernels): each joint's packed plan,
        # each query's distances |p_k - x| from the units (m), as _extra_var computes them
        self._packed = {j.name: pack_plan(joint_plan(j, self._hold[j.name])) for j in model.joints}
        self._dist_m = {(seg, key): np.linalg.norm(plan.positions_m - qw.point_m[None], axis=1)
                        for seg, plan in self.plans.items() for key, qw in plan.queries.items()}
        # and per segment, its queries' tables stacked (accmocap.separate._kernels.segment_rows)
        self._seg_tables = {}
        for seg, plan in self.plans.items():
            keys = list(plan.queries)
            qws = [plan.queries[k] for k in keys]
            self._seg_tables[seg] = {
                "keys": keys, "idx": _ro(plan.unit_index.astype(np.int64)), "R": _ro(plan.R_segment_unit),
                "A": _ro(np.stack([self._A[(seg, k)] for k in keys])),
                "W": _ro(np.stack([np.asarray(qw.W_by_pattern, float) for qw in qws])),
                "dist": _ro(np.stack([self._dist_m[(seg, k)] for k in keys])),
                "offset": _ro(np.array([qw.offset_m for qw in qws], float))}
        self.unobservable = unobservable_dofs(model)
        if warn_unobservable and self.unobservable:
            warn(f"{mode} cannot observe " + "; ".join(f"{d} ({why})" for d, why in self.unobservable.items())
                 + ": these are reported as NaN, not estimated", ObservabilityWarning)
        self._unobs_idx = [model.dof_names.index(d) for d in self.unobservable]
        self.geometry_notes = []
        tol = collinear_tol_mm / 1000.0
        for plan in self.plans.values():
            used = set(plan.unit_names)
            unused = [u.name for u in model.units_on(plan.segment) if u.name not in used]
            if unused:
                self.geometry_notes.append(
                    f"segment '{plan.segment}': unit(s) {', '.join(unused)} not used by '{mode}' (it pairs "
                    f"{' and '.join(plan.unit_names)}); use method 'rigid' to use every unit")
            for qw in plan.queries.values():
                if qw.offset_m > tol:
                    bias = offset_bias_g(qw.offset_m, rate_radps, accel_radps2)
                    ang = f" ({plan.line_angle_deg:.1f} deg)" if plan.line_angle_deg is not None and \
                        qw.what == "joint centre" else ""
                    self.geometry_notes.append(
                        f"segment '{plan.segment}': the {qw.what} is {qw.offset_m * 1000:.1f} mm{ang} off the "
                        f"{'line' if plan.m == 2 else 'span'} of units {', '.join(plan.unit_names)}; at {np.degrees(rate_radps):.0f} deg/s and "
                        f"{np.degrees(accel_radps2):.0f} deg/s^2 the unremoved motion term is about "
                        f"{bias * 1000:.0f} mg (~{np.degrees(bias):.1f} deg of angle error)")
        if warn_geometry:
            for note in self.geometry_notes:
                warn(note, GeometryWarning)

    # ------------------------------------------------------------------ state
    def init_state(self) -> dict:
        """``prev_q`` (ndof,) last angles; ``dt_s`` (1,) sample interval once known; per tracked vector
        ``zi:<segment>:<key>`` the filter state (order, 3) and ``last:<segment>:<key>`` (3,) its last input."""
        st = {"prev_q": None, "dt_s": None, "t_last": None, "n_seen": None}
        if self.track_jerk is not None:
            for seg, plan in self.plans.items():
                for key in plan.queries:
                    st[f"zi:{seg}:{key}"] = None
                    st[f"last:{seg}:{key}"] = None
        return st

    def _tracker(self, dt, sd_g):
        """The tracking filter for this sample interval and noise level (``ca_tracker`` caches it; the
        rounding keeps chunks whose median interval differs in the last bits on one filter)."""
        from .tracking import ca_tracker
        return ca_tracker(round(dt, 12), round(sd_g, 12), self.track_jerk)

    def _track(self, state, new_state, time_s, est):
        """Causal smoothing of every separated vector; returns the new estimates and, per key, the
        factor (scalar or (N,)) by which the smoothing scales the noise variance."""
        n = len(time_s)
        n_seen = 0 if state["n_seen"] is None else int(state["n_seen"][0])
        new_state["n_seen"] = np.array([n_seen + n])
        dt = state["dt_s"]
        if dt is None:
            t_all = time_s if state["t_last"] is None else np.r_[state["t_last"], time_s]
            if len(t_all) < 2:
                # a first chunk of one sample: a filter started at rest on it outputs it unchanged
                for (seg, key), (u, *_r) in est.items():
                    new_state[f"last:{seg}:{key}"] = u[-1].copy()
                return est, {k: 1.0 for k in est}
            dt = np.array([float(np.median(np.diff(t_all)))])
        new_state["dt_s"] = dt
        out, scale = {}, {}
        for (seg, key), (u, C, ex, lost, none) in est.items():
            c_ref = C if C.ndim == 2 else self.plans[seg].queries[key].C_by_pattern[-1]
            sd_g = float(np.sqrt(np.trace(c_ref) / 3.0))
            b, a, zi0, vfac = self._tracker(float(dt[0]), sd_g)
            zi = state[f"zi:{seg}:{key}"]
            last = state[f"last:{seg}:{key}"]
            if none.any():   # hold the last input through samples without data
                if last is None and none[0] and not none.all():
                    last = u[int(np.argmin(none))]      # no data yet: start from the first real sample
                u = _forward_fill(u, none, last)
            if zi is None and last is None:
                # the very first sample: output unchanged, the filter at rest on it, filtering from the
                # next sample -- exactly what a first chunk of one sample does (below), so that a run
                # gives the same bits however it is split into chunks
                zi = zi0[:, None] * u[0]
                y1, zf = _lfilter(b, a, u[1:], zi)
                y = np.concatenate([u[:1], y1])
            else:
                if zi is None:   # the filter at rest on the first sample (a first chunk of one sample)
                    zi = zi0[:, None] * last
                y, zf = _lfilter(b, a, u, zi)
            new_state[f"zi:{seg}:{key}"] = zf
            new_state[f"last:{seg}:{key}"] = u[-1].copy() if n else last
            out[(seg, key)] = (y, C, ex, lost, none)
            if n_seen >= len(vfac) - 1:
                scale[(seg, key)] = float(vfac[-1])
            else:
                scale[(seg, key)] = vfac[np.minimum(np.arange(n_seen, n_seen + n), len(vfac) - 1)]
                if n_seen == 0:     # the first sample is passed unchanged (as a one-sample first chunk)
                    scale[(seg, key)] = np.where(np.arange(n) == 0, 1.0, scale[(seg, key)])
        return out, scale

    def _extra_var(self, f_g, valid, est) -> dict:
        """Per separated vector, (N,) g^2 per axis (isotropic) that the noise covariance leaves out: each
        unit's residual mounting rotation (``mounting_sd_deg``: ``sum_k w_k^2 |f_k|^2 sin^2``) and
        position error (``position_sd_mm``), plus the query point's offset from the units' span, both
        through the motion term ``K``, whose size is read from the units' own spread (``|f_k - u| /
        |p_k - x|``, the largest over the units).  A fixed geometry error does not average out, so it is
        added to every frame's variance."""
        n = f_g.shape[0]
        out = {}
        for seg, plan in self.plans.items():
            idx = plan.unit_index
            fk = f_g[:, idx]                                            # (N, m, 3) unit frames
            with np.errstate(invalid="ignore", over="ignore"):
                n2 = np.einsum("nki,nki->nk", fk, fk)
            v = np.isfinite(n2) if valid is None else valid[:, idx] & np.isfinite(n2)
            n2 = np.where(v, n2, 0.0)
            codes = v.astype(np.int64) @ (1 << np.arange(plan.m))
            # each unit's reading in the segment frame, for the spread
            fs = [np.einsum("ij,nj->ni", plan.R_segment_unit[k], np.where(v[:, k, None], fk[:, k], 0.0))
                  for k in range(plan.m)]
            for key, qw in plan.queries.items():
                W2 = np.square(np.asarray(qw.W_by_pattern, float))[codes]          # (N, m) the weights squared
                u = est[(seg, key)][0]
                d = self._dist_m[(seg, key)]                                    # (m,) m
                kk = np.zeros(n)              # the size of K, g/m: the largest |f_k - u| / |p_k - x| (NaN wins)
                with np.errstate(invalid="ignore", over="ignore"):
                    for k in range(plan.m):
                        if d[k] > 1e-3:
                            kk = np.maximum(kk, np.where(v[:, k], np.sqrt(sq_norms(fs[k] - u)) / d[k], 0.0))
                kk = np.nan_to_num(kk)
                # sums over the m units by einsum (a reduction over a short axis is several times slower)
                ev = np.einsum("nk,nk->n", W2, n2) * self._mount_var \
                    + kk * kk * (np.einsum("nk->n", W2) * self._pos_var_m2 + qw.offset_m ** 2)
                out[(seg, key)] = np.nan_to_num(ev)
        return out

    # ------------------------------------------------------------------ separation (shared with `separate`)
    def segment_estimates(self, f_g: np.ndarray, valid: np.ndarray | None = None) -> dict:
        """Per segment and query point: ``(u (N,3) g in the segment frame, C (N,3,3) or (3,3) g^2,
        excluded (N,) bool, lost (N,) bool, none (N,) bool)``.  Keys ``(segment, "origin")`` (the
        segment's joint centre) and ``(segment, child_joint_name)``.  ``lost``: too few valid units
        remained to separate (gravity and motion mixed); ``none``: no valid unit."""
        if jit_enabled():
            return self._estimates_compiled(f_g, valid, False)[0]
        n = f_g.shape[0]
        out = {}
        zeros = np.zeros(n, dtype=bool)
        for seg, plan in self.plans.items():
            idx = plan.unit_index
            # element-wise sums in a fixed order (no matrix product, whose BLAS kernel and summation
            # order change with the number of rows): each row's result is the same bits whatever
            # chunk it comes in, so batch equals streaming exactly (tests/test_batch_stream.py)
            full = (1 << plan.m) - 1
            if valid is None or valid[:, idx].all():
                FT = np.ascontiguousarray(f_g[:, idx].reshape(n, 3 * plan.m).T)
                for key, qw in plan.queries.items():
                    u = _apply_rows(self._A[(seg, key)][full], FT)
                    out[(seg, key)] = (u, qw.C_by_pattern[full], zeros,
                                       np.full(n, bool(qw.lost_by_pattern[full])), zeros)
                continue
            v = valid[:, idx]
            codes = v.astype(np.int64) @ (1 << np.arange(plan.m))
            F = np.where(v[:, :, None], f_g[:, idx], 0.0).reshape(n, 3 * plan.m)
            FT = np.ascontiguousarray(F.T)
            excluded = codes != full
            none = codes == 0
            for key, qw in plan.queries.items():
                u = _apply_rows(self._A[(seg, key)][codes], FT)
                out[(seg, key)] = (u, qw.C_by_pattern[codes], excluded, qw.lost_by_pattern[codes], none)
        return out

    def _estimates_compiled(self, f_g, valid, with_extra: bool):
        """``(segment_estimates(f_g, valid), _extra_var(...) if with_extra else None)`` by
        :func:`accmocap.separate._kernels.segment_rows`, one call per segment (the separated vectors
        the same bits; the numpy code is the reference)."""
        from ._kernels import segment_rows
        from ..fuse._kernels import ro
        f = ro(np.asarray(f_g, float))
        n = f.shape[0]
        v = ro(np.zeros((1, 1), bool) if valid is None else np.asarray(valid, bool))
        zeros = np.zeros(n, dtype=bool)
        est, extra = {}, ({} if with_extra else None)
        for seg, plan in self.plans.items():
            t = self._seg_tables[seg]
            nq = len(t["keys"])
            U = np.empty((nq, n, 3))
            codes = np.empty(n, np.int64)
            EV = np.empty((nq, n if with_extra else 0))
            segment_rows(f, t["idx"], v, valid is not None, t["A"], with_extra, t["R"], t["W"], t["dist"],
                         t["offset"], self._mount_var, self._pos_var_m2, U, codes, EV)
            full = (1 << plan.m) - 1
            all_valid = valid is None or valid[:, plan.unit_index].all()
            for c, key in enumerate(t["keys"]):
                qw = plan.queries[key]
                if all_valid:
                    est[(seg, key)] = (U[c], qw.C_by_pattern[full], zeros, np.full(n, bool(qw.lost_by_pattern[full])),
                                       zeros)
                else:
                    est[(seg, key)] = (U[c], qw.C_by_pattern[codes], codes != full, qw.lost_by_pattern[codes],
                                       codes == 0)
                if with_extra:
                    extra[(seg, key)] = EV[c]
        return est, extra

    # ------------------------------------------------------------------ one step
    def _joints_numpy(self, est, extra, scale, prev, q, sd, flags):
        """Every joint's angles, sd and flags from the separated vectors, into q, sd (N, D) and flags
        (N, J): numpy, vectorised over time (the reference of :meth:`_joints_compiled`)."""
        model = self.model
        n = len(q)
        up = model.up_world
        for ji, j in enumerate(model.joints):
            uS, CS, exS, lostS, noneS = est[(j.segment, "origin")]
            n2S = sq_norms(uS)
            if j.parent == WORLD:
                uP, CP = np.broadcast_to(up, (n, 3)), None
                exP = noneP = np.zeros(n, dtype=bool)
                # a fixed base sees gravity alone at the root joint: |f0| = 1 g; otherwise the base accelerates
                lostP = np.abs(np.sqrt(n2S) - 1.0) > self.root_tol_g
            else:
                uP, CP, exP, lostP, noneP = est[(j.parent, j.name)]
            n2 = (sq_norms(uP), n2S)                     # computed once for the solver and the Jacobian
            prev_j = None if prev is None else prev[j.dof_slice]
            hold = self._hold[j.name]
            qj, fj, _ = solve_joint(j, uP, uS, prev_j, singular_deg=self.singular_deg, hold=hold, sq_norms=n2)
            fj |= np.where(exS | exP, FLAG_UNIT_EXCLUDED, 0)
            fj |= np.where(lostS | lostP, FLAG_MOTION, 0)
            none = noneS | noneP
            if sd is not None:
                J_P, J_S = angle_jacobian(j, uP, uS, qj, hold=hold, parent=CP is not None, sq_norms=n2)
                var = _quad(J_S, CS) * _col(1.0 if scale is None else scale[(j.segment, "origin")])
                if extra is not None:
                    var = var + np.einsum("nai,nai->na", J_S, J_S) * extra[(j.segment, "origin")][:, None]
                if CP is not None:
                    var = var + _quad(J_P, CP) * _col(1.0 if scale is None else scale[(j.parent, j.name)])
                    if extra is not None:
                        var = var + np.einsum("nai,nai->na", J_P, J_P) * extra[(j.parent, j.name)][:, None]
                sd[:, j.dof_slice] = np.sqrt(var)
            if none.any():
                fj = np.where(none, fj | FLAG_NO_DATA, fj)
                qj = _forward_fill(qj, none, prev_j)
                if sd is not None:
                    sd[none, j.dof_slice] = np.nan
            q[:, j.dof_slice] = qj
            flags[:, ji] = fj

    def _joints_compiled(self, est, extra, scale, prev, q, sd, flags):
        """:meth:`_joints_numpy` by :func:`accmocap.separate._kernels.joint_rows`, one joint per call."""
        from ._kernels import joint_rows
        from ..fuse._kernels import ro
        up = ro(np.asarray(self.model.up_world, float))
        sing_sin = math.sin(math.radians(self.singular_deg))
        no_extra = ro(np.zeros(1))
        no_cov = ro(np.zeros((1, 3, 3)))
        sd_out = np.zeros((0, q.shape[1])) if sd is None else sd

        def per_row(x):     # the variance factor, a constant or one per sample: 1 or N rows
            return ro(np.atleast_1d(np.asarray(x, float)))

        for ji, j in enumerate(self.model.joints):
            uS, CS, exS, lostS, noneS = est[(j.segment, "origin")]
            sS = 1.0 if scale is None else scale[(j.segment, "origin")]
            eS = no_extra if extra is None else extra[(j.segment, "origin")]
            root = j.parent == WORLD
            if root:
                uP, CP, sP, eP = uS, no_cov, 1.0, no_extra
                excluded, lost, none = exS, lostS, noneS
            else:
                uP, CP, exP, lostP, noneP = est[(j.parent, j.name)]
                sP = 1.0 if scale is None else scale[(j.parent, j.name)]
                eP = no_extra if extra is None else extra[(j.parent, j.name)]
                excluded, lost, none = exS | exP, lostS | lostP, noneS | noneP
            ip, fp = self._packed[j.name]
            d = j.ndof
            prev_j = np.zeros(d) if prev is None else np.asarray(prev[j.dof_slice], float)
            joint_rows(ip, fp, sing_sin, root, up, ro(uP), ro(uS),
                       ro(CS.reshape(-1, 3, 3)), per_row(sS), ro(eS), ro(CP.reshape(-1, 3, 3)), per_row(sP),
                       ro(eP), ro(excluded), ro(lost), ro(none), self.root_tol_g, ro(prev_j), prev is not None,
                       sd is not None, j.dof_offset, q, sd_out, flags, ji)

    def step(self, state: dict, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray):
        model = self.model
        n = len(time_s)
        prev = state["prev_q"]
        q = np.zeros((n, model.ndof))
        sd = np.zeros((n, model.ndof)) if self.with_sd else None
        flags = np.zeros((n, len(model.joints)), dtype=np.int64)
        want_extra = self.with_sd and (self._mount_var > 0 or self._pos_var_m2 > 0)
        if jit_enabled():
            est, extra = self._estimates_compiled(f_g, valid, want_extra)
        else:
            est = self.segment_estimates(f_g, valid)
            extra = self._extra_var(f_g, valid, est) if want_extra else None
        new_state = dict(state)
        scale = None
        if self.track_jerk is not None and n:
            est, scale = self._track(state, new_state, time_s, est)
        if jit_enabled():
            self._joints_compiled(est, extra, scale, prev, q, sd, flags)
        else:
            self._joints_numpy(est, extra, scale, prev, q, sd, flags)
        new_state["prev_q"] = q[-1].copy() if n else prev
        new_state["t_last"] = np.array([float(time_s[-1])]) if n else state["t_last"]
        if self._unobs_idx:
            q[:, self._unobs_idx] = np.nan
            if sd is not None:
                sd[:, self._unobs_idx] = np.nan
        return MethodOutput(q, sd, flags), new_state


def _apply_rows(A, FT):
    """``u = A f`` for every row, with ``f`` the segment's stacked readings: A (3, 3m) or (N, 3, 3m),
    FT (3m, N) -> (N, 3).  Summed over the 3m inputs in a fixed order with element-wise operations,
    so a row gives the same bits with a constant A as with its own (the all-valid and the per-pattern
    paths agree) and whatever the number of rows."""
    n = FT.shape[1]
    out = np.empty((n, 3))
    for i in range(3):
        o = FT[0] * A[..., i, 0]
        for r in range(1, FT.shape[0]):
            o += FT[r] * A[..., i, r]
        out[:, i] = o
    return out


def _lfilter(b, a, u, zi):
    """``scipy.signal.lfilter(b, a, u, axis=0, zi=zi)`` for u (N, 3): by the compiled
    :func:`accmocap.separate._kernels.iir_rows` (the same bits) where numba is enabled."""
    if not jit_enabled():
        from scipy.signal import lfilter
        return lfilter(b, a, u, axis=0, zi=zi)
    from ._kernels import iir_rows
    from ..fuse._kernels import ro
    y = np.empty((len(u), 3))
    z = np.array(zi, float)
    iir_rows(ro(np.asarray(b, float)), ro(np.asarray(a, float)), ro(np.asarray(u, float)), z, y)
    return y, z


def _ro(a):
    """A read-only C-contiguous copy (the kernels' constant inputs: one compiled signature)."""
    a = np.array(a, order="C")
    a.flags.writeable = False
    return a


def _quad(J, C):
    """Diagonal of ``J C J^T``: J (N, d, 3), C (3, 3) or (N, 3, 3) -> (N, d).  Two einsums (``J C``,
    then the row products): the three-operand einsum loops over the 9 entries of C per row, 2-3x
    slower; no matrix product, whose summation order changes with the number of rows."""
    JC = np.einsum("nai,ij->naj" if C.ndim == 2 else "nai,nij->naj", J, C)
    return np.einsum("nai,nai->na", JC, J)


def _col(s):
    return s[:, None] if np.ndim(s) else s


def _forward_fill(q, missing, prev):
    """Rows flagged ``missing`` take the last good row before them (or ``prev``, or zeros); vectorised."""
    n = len(q)
    idx = np.where(~missing, np.arange(n), -1)
    np.maximum.accumulate(idx, out=idx)
    first = np.zeros(q.shape[1]) if prev is None else np.asarray(prev, float)
    return np.where((idx >= 0)[:, None], q[np.maximum(idx, 0)], first)
