"""Compiled twins of the per-frame work of the ``dual`` and ``rigid`` methods (numba, optional).

The numpy code of :class:`accmocap.separate.method.SeparationMethod` is the reference; these kernels
do the same float64 operations one sample at a time, in one pass instead of some thirty array passes
(``tests/test_separate_speed_jit.py`` checks the two agree to 1e-12 on random inputs; the angles and
flags come out the same bits wherever the solve is not at a roundoff's distance from a branch or a
limit):

* :func:`joint_rows`: one joint over N samples: the solve of
  :func:`accmocap.angles.solve.solve_joint` (both branches, the wrap into the limits, continuity with
  the previous sample), the analytic Jacobians of :func:`accmocap.angles.jacobian.angle_jacobian`,
  the angles' variance ``diag(J_S C_S J_S^T) s_S + |J_S|^2 e_S (+ the parent's terms)``, the flags and
  the hold of the last angles where no unit has data (``_forward_fill``).
* :func:`segment_rows`: one segment's separated vectors (:meth:`SeparationMethod.segment_estimates`,
  the same bits) and their geometry-prior variance (:meth:`SeparationMethod._extra_var`).
* :func:`iir_rows`: the tracking filter (``scipy.signal.lfilter`` of :meth:`SeparationMethod._track`,
  the same bits).

A joint's constants are the ``ip``/``fp`` rows of :func:`accmocap.angles._kernels.pack_plan` (the
layout the gravity method's kernel uses); the scalar helpers are shared with
:mod:`accmocap.fuse._kernels`.  Inputs that are a constant or one value per sample (a covariance,
the tracker's variance factor, the extra variance) come as arrays of 1 or N rows: row ``i`` of a
1-row array is row 0.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from ..angles._kernels import (FP_C, FP_FTC, FP_HI, FP_LO, FP_PS, IP_D, IP_FRAMED, IP_I1, IP_I2, IP_I3,
                               IP_IDX0, IP_IDX1, IP_NSUB, IP_ZERO_FIRST, maxz, pick_branch, wrap_lim1_fast)
from ..flags import FLAG_AMBIGUOUS, FLAG_MOTION, FLAG_NO_DATA, FLAG_OUT_OF_LIMITS, FLAG_SINGULAR, FLAG_UNIT_EXCLUDED
from ..fuse._kernels import _about, _cross, _rotT

__all__ = ["joint_rows", "segment_rows", "iir_rows"]

_NO_DATA = int(FLAG_NO_DATA)
_SINGULAR = int(FLAG_SINGULAR)
_AMBIGUOUS = int(FLAG_AMBIGUOUS)
_OUT_OF_LIMITS = int(FLAG_OUT_OF_LIMITS)
_UNIT_EXCLUDED = int(FLAG_UNIT_EXCLUDED)
_MOTION = int(FLAG_MOTION)
TINY = 1e-300          # accmocap.angles.solve.TINY
REG = 1e-12            # angle_jacobian's default regularisation
IN_LIMITS_TOL_RAD = 1e-12
_DBL_MAX = np.finfo(np.float64).max


@njit(error_model="numpy")
def _nan_to_num(x):
    """``np.nan_to_num`` of a scalar: NaN -> 0, +-inf -> +-the largest float."""
    if x != x:
        return 0.0
    if x == np.inf:
        return _DBL_MAX
    if x == -np.inf:
        return -_DBL_MAX
    return x


@njit(error_model="numpy")
def joint_rows(ip, fp, sing_sin, root, up, uP, uS, CS, sS, eS, CP, sP, eP, excluded, lost, none, root_tol_g,
               prev, has_prev, with_sd, off, q_out, sd_out, flags_out, jcol):
    """One joint of :meth:`SeparationMethod.step` over N samples.

    ip, fp: :func:`~accmocap.angles._kernels.pack_plan` of the joint (and held DOF); sing_sin: sine of
    the singular angle.  The parent's vector: ``up`` (3,) for a root (``root``: its covariance is
    exact, no J_P), else ``uP`` (N, 3) with covariance CP (1 or N, 3, 3) g^2, variance factor sP (1 or
    N,) and extra variance eP (1 or N,) g^2.  The segment's vector uS (N, 3) with CS, sS, eS alike.
    excluded, lost, none (N,) bool: a unit left out (UNIT_EXCLUDED), separation lost (MOTION), no
    unit (NO_DATA: the last angles are held, the sd is NaN); a root also flags MOTION where
    ``| |u_S| - 1 | > root_tol_g``.  prev (d,) the previous chunk's last angles where ``has_prev``.
    Writes columns ``off .. off + d`` of q_out, sd_out (N, D) (sd_out only ``with_sd``) and column
    ``jcol`` of flags_out (N, J)."""
    n = uS.shape[0]
    d = ip[IP_D]
    nsub = ip[IP_NSUB]
    i1 = ip[IP_I1]
    i2, i3 = ip[IP_I2], ip[IP_I3]
    idx0, idx1 = ip[IP_IDX0], ip[IP_IDX1]
    framed = ip[IP_FRAMED] != 0
    ps = fp[FP_PS]
    cand = np.zeros((2, 3))
    q = np.zeros(3)
    PQ = np.zeros(3)         # the previous sample's solved angles (continuity; before any hold)
    LG = np.zeros(3)         # the last angles with data (held where none)
    ww = np.zeros(3)
    JP = np.zeros((3, 3))
    JS = np.zeros((3, 3))
    for r in range(d):
        PQ[r] = prev[r]
        LG[r] = prev[r] if has_prev else 0.0
    hp = has_prev
    for i in range(n):
        if root:
            u0, u1, u2 = up[0], up[1], up[2]
        else:
            u0, u1, u2 = uP[i, 0], uP[i, 1], uP[i, 2]
        v0, v1, v2 = uS[i, 0], uS[i, 1], uS[i, 2]
        # squared norms summed as numpy's einsum does (x0^2 + x2^2) + x1^2 (sq_norms): the same bits
        n2P = (u0 * u0 + u2 * u2) + u1 * u1
        n2S = (v0 * v0 + v2 * v2) + v1 * v1
        # ---- the solve (solve_joint): unit vectors, then into the joint's axes frame
        nPs = max(math.sqrt(n2P), TINY)
        nSs = max(math.sqrt(n2S), TINY)
        p0, p1, p2 = u0 / nPs, u1 / nPs, u2 / nPs
        s0, s1, s2 = v0 / nSs, v1 / nSs, v2 / nSs
        if framed:
            # u_P C and u_S F^T C, each sum started at +0 as numpy's BLAS product starts it: a vector of
            # zeros (a sample without data, per sample) then turns into +0, whose solution (atan2(+0, c)
            # = +pi where c < 0) is the next sample's continuity reference on both paths
            a0 = 0.0 + p0 * fp[FP_C] + p1 * fp[FP_C + 3] + p2 * fp[FP_C + 6]
            a1 = 0.0 + p0 * fp[FP_C + 1] + p1 * fp[FP_C + 4] + p2 * fp[FP_C + 7]
            a2 = 0.0 + p0 * fp[FP_C + 2] + p1 * fp[FP_C + 5] + p2 * fp[FP_C + 8]
            b0 = 0.0 + s0 * fp[FP_FTC] + s1 * fp[FP_FTC + 3] + s2 * fp[FP_FTC + 6]
            b1 = 0.0 + s0 * fp[FP_FTC + 1] + s1 * fp[FP_FTC + 4] + s2 * fp[FP_FTC + 7]
            b2 = 0.0 + s0 * fp[FP_FTC + 2] + s1 * fp[FP_FTC + 5] + s2 * fp[FP_FTC + 8]
            p0, p1, p2, s0, s1, s2 = a0, a1, a2, b0, b1, b2
        PP = (p0, p1, p2)
        SS = (s0, s1, s2)
        flags = 0
        pick = 0
        c3_solve = 0.0
        if nsub == 1:
            q1, mag = _about(i1, s0, s1, s2, p0, p1, p2)
            if mag < sing_sin ** 2:
                flags |= _SINGULAR
            lo, hi = fp[FP_LO], fp[FP_HI]
            xq = wrap_lim1_fast(q1, lo, hi)
            if not maxz(lo - xq) + maxz(xq - hi) <= IN_LIMITS_TOL_RAD:
                flags |= _OUT_OF_LIMITS
            q[0] = xq
        else:
            c1 = PP[i1]
            c2 = SS[i2]
            s1sq = 1.0 - c1 ** 2
            s2sq = 1 - c2 ** 2
            c3 = math.sqrt(maxz(s1sq - c2 ** 2))
            for b in range(2):      # w = c1 a1 + c2 a2 +- c3 a3 on the '+' and '-' branch
                ww[i1] = c1
                ww[i2] = c2
                ww[i3] = c3 * (ps * (1.0 if b == 0 else -1.0))
                for r in range(3):
                    cand[b, r] = 0.0
                cand[b, idx0] = _about(i1, ww[0], ww[1], ww[2], p0, p1, p2)[0]
                cand[b, idx1] = _about(i2, s0, s1, s2, ww[0], ww[1], ww[2])[0]
            if math.sqrt(maxz(s1sq)) < sing_sin or math.sqrt(maxz(s2sq)) < sing_sin or c3 < sing_sin:
                flags |= _SINGULAR
            pick, oob, amb = pick_branch(cand, d, fp, PQ, hp, ip[IP_ZERO_FIRST])
            if oob:
                flags |= _OUT_OF_LIMITS
            if amb:
                flags |= _AMBIGUOUS
            for r in range(d):
                q[r] = cand[pick, r]
            c3_solve = c3
        for r in range(d):
            PQ[r] = q[r]
        hp = True
        # ---- the angles' variance through the Jacobians (angle_jacobian), in the axes frame
        if with_sd:
            if framed:   # u_P C, u_S F^T C, un-normalised (their norms are those of u_P, u_S)
                t10 = u0 * fp[FP_C] + u1 * fp[FP_C + 3] + u2 * fp[FP_C + 6]
                t11 = u0 * fp[FP_C + 1] + u1 * fp[FP_C + 4] + u2 * fp[FP_C + 7]
                t12 = u0 * fp[FP_C + 2] + u1 * fp[FP_C + 5] + u2 * fp[FP_C + 8]
                t20 = v0 * fp[FP_FTC] + v1 * fp[FP_FTC + 3] + v2 * fp[FP_FTC + 6]
                t21 = v0 * fp[FP_FTC + 1] + v1 * fp[FP_FTC + 4] + v2 * fp[FP_FTC + 7]
                t22 = v0 * fp[FP_FTC + 2] + v1 * fp[FP_FTC + 5] + v2 * fp[FP_FTC + 8]
            else:
                t10, t11, t12, t20, t21, t22 = u0, u1, u2, v0, v1, v2
            nPj = math.sqrt(max(n2P, TINY))
            nSj = math.sqrt(max(n2S, TINY))
            P0, P1, P2 = t10 / nPj, t11 / nPj, t12 / nPj
            S0, S1, S2 = t20 / nSj, t21 / nSj, t22 / nSj
            Pv = (P0, P1, P2)
            Sv = (S0, S1, S2)
            for r in range(3):
                for a in range(3):
                    JS[r, a] = 0.0
                    JP[r, a] = 0.0
            # rows of J_hat (derivatives with respect to the unit vectors): P then S, per solved DOF
            if nsub == 1:
                dP = (1.0 - Pv[i1]) * (1.0 + Pv[i1]) + REG          # |P_perp|^2 + reg
                dS = (1.0 - Sv[i1]) * (1.0 + Sv[i1]) + REG
                x0, x1, x2 = _cross(i1, P0, P1, P2)
                y0, y1, y2 = _cross(i1, S0, S1, S2)
                rows = ((x0 / dP, x1 / dP, x2 / dP), (-y0 / dS, -y1 / dS, -y2 / dS),
                        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
                nrows = 1
            else:
                c1, c2 = Pv[i1], Sv[i2]
                if c3_solve > 1e-8:
                    # the branch's sign of c3 = (R_a1(q1)^T P) . a3: + on the '+' branch, - on the '-'
                    # one; numpy reads it from q (a cos and a sin), the same sign wherever c3 is well
                    # above a roundoff (as in accmocap.fuse._kernels)
                    sign = 1.0 if pick == 0 else -1.0
                else:
                    ang = q[idx0]
                    w0, w1, w2 = _rotT(i1, math.cos(ang), math.sin(ang), P0, P1, P2)
                    wv = (w0, w1, w2)
                    sign = 1.0 if ps * wv[i3] >= 0 else -1.0
                s1sq = 1.0 - c1 ** 2
                c3 = sign * math.sqrt(maxz(s1sq - c2 ** 2) + REG)
                dd1 = s1sq + REG
                dd2 = 1.0 - c2 ** 2 + REG
                kk = c1 * c2 / c3
                inv_c3 = 1.0 / c3
                x0, x1, x2 = _cross(i1, P0, P1, P2)
                y0, y1, y2 = _cross(i2, S0, S1, S2)
                e1 = (1.0 if i1 == 0 else 0.0, 1.0 if i1 == 1 else 0.0, 1.0 if i1 == 2 else 0.0)
                e2 = (1.0 if i2 == 0 else 0.0, 1.0 if i2 == 1 else 0.0, 1.0 if i2 == 2 else 0.0)
                rows = ((x0 / dd1 + kk / dd1 * e1[0], x1 / dd1 + kk / dd1 * e1[1], x2 / dd1 + kk / dd1 * e1[2]),
                        (inv_c3 * e2[0], inv_c3 * e2[1], inv_c3 * e2[2]),
                        (inv_c3 * e1[0], inv_c3 * e1[1], inv_c3 * e1[2]),
                        (kk / dd2 * e2[0] - y0 / dd2, kk / dd2 * e2[1] - y1 / dd2, kk / dd2 * e2[2] - y2 / dd2))
                nrows = 2
            # through the normalisation: J = (row - (row . u) u) / |u|
            for m in range(nrows):
                r = idx0 if m == 0 else idx1
                rp = rows[2 * m]
                rs = rows[2 * m + 1]
                if not root:
                    dot = rp[0] * P0 + rp[1] * P1 + rp[2] * P2
                    JP[r, 0] = (rp[0] - dot * P0) / nPj
                    JP[r, 1] = (rp[1] - dot * P1) / nPj
                    JP[r, 2] = (rp[2] - dot * P2) / nPj
                dot = rs[0] * S0 + rs[1] * S1 + rs[2] * S2
                JS[r, 0] = (rs[0] - dot * S0) / nSj
                JS[r, 1] = (rs[1] - dot * S1) / nSj
                JS[r, 2] = (rs[2] - dot * S2) / nSj
            if framed:   # back from the axes frame: J_P C^T, J_S (F^T C)^T
                for r in range(d):
                    if not root:
                        z0, z1, z2 = JP[r, 0], JP[r, 1], JP[r, 2]
                        for a in range(3):
                            JP[r, a] = z0 * fp[FP_C + 3 * a] + z1 * fp[FP_C + 3 * a + 1] + z2 * fp[FP_C + 3 * a + 2]
                    z0, z1, z2 = JS[r, 0], JS[r, 1], JS[r, 2]
                    for a in range(3):
                        JS[r, a] = (z0 * fp[FP_FTC + 3 * a] + z1 * fp[FP_FTC + 3 * a + 1]
                                    + z2 * fp[FP_FTC + 3 * a + 2])
            # var = diag(J_S C_S J_S^T) s_S + |J_S|^2 e_S (+ the same for the parent)
            cs = i if CS.shape[0] > 1 else 0
            ss = sS[i if sS.shape[0] > 1 else 0]
            es = eS[i if eS.shape[0] > 1 else 0]
            cp = i if CP.shape[0] > 1 else 0
            sp = sP[i if sP.shape[0] > 1 else 0]
            ep = eP[i if eP.shape[0] > 1 else 0]
            for r in range(d):
                quad = 0.0
                for a in range(3):
                    quad += JS[r, a] * (CS[cs, a, 0] * JS[r, 0] + CS[cs, a, 1] * JS[r, 1] + CS[cs, a, 2] * JS[r, 2])
                var = quad * ss + ((JS[r, 0] ** 2 + JS[r, 2] ** 2) + JS[r, 1] ** 2) * es
                if not root:
                    quad = 0.0
                    for a in range(3):
                        quad += JP[r, a] * (CP[cp, a, 0] * JP[r, 0] + CP[cp, a, 1] * JP[r, 1]
                                            + CP[cp, a, 2] * JP[r, 2])
                    var = var + quad * sp + ((JP[r, 0] ** 2 + JP[r, 2] ** 2) + JP[r, 1] ** 2) * ep
                sd_out[i, off + r] = math.sqrt(var) if not none[i] else np.nan
        # ---- flags; the last angles with data held where no unit has any
        if excluded[i]:
            flags |= _UNIT_EXCLUDED
        if lost[i] or (root and abs(math.sqrt(n2S) - 1.0) > root_tol_g):
            flags |= _MOTION
        if none[i]:
            flags |= _NO_DATA
            for r in range(d):
                q_out[i, off + r] = LG[r]
        else:
            for r in range(d):
                q_out[i, off + r] = q[r]
                LG[r] = q[r]
        flags_out[i, jcol] = flags


@njit(error_model="numpy")
def segment_rows(f, unit_idx, valid, has_valid, A, with_extra, R, W, dist_m, offset_m, mount_var, pos_var_m2,
                 U, codes, EV):
    """One segment's separated vectors over N samples (:meth:`SeparationMethod.segment_estimates`) and,
    ``with_extra``, their geometry-prior variance (:meth:`SeparationMethod._extra_var`), for its Q
    query points at once (the readings are read once per sample).

    f (N, K, 3) the readings, unit frames, g; unit_idx (m,) the segment's units; valid (N, K) where
    ``has_valid``; A (Q, 2^m, 3, 3m) per query and valid-unit pattern, ``u = A_c f`` with ``f`` the
    stacked readings (a unit without data reads 0), summed over the 3m inputs in the order of
    ``_apply_rows`` (the same bits); R (m, 3, 3) ``R_segment_unit``; W (Q, 2^m, m) the weights;
    dist_m (Q, m) each unit's distance from the query point; offset_m (Q,) the point's offset from
    the units' span.  Writes U (Q, N, 3) segment frame, g; codes (N,) the pattern (bit k: unit k
    valid); EV (Q, N) g^2 where ``with_extra``."""
    n = f.shape[0]
    m = unit_idx.shape[0]
    nq = A.shape[0]
    x = np.zeros(3 * m)
    fs = np.zeros((m, 3))
    n2 = np.zeros(m)
    ok = np.zeros(m, np.bool_)
    for i in range(n):
        # ---- the separation
        code = 0
        for k in range(m):
            ui = unit_idx[k]
            v = valid[i, ui] if has_valid else True
            if v:
                code |= 1 << k
            for a in range(3):
                x[3 * k + a] = f[i, ui, a] if v else 0.0
        codes[i] = code
        for c in range(nq):
            for a in range(3):
                acc = x[0] * A[c, code, a, 0]
                for r in range(1, 3 * m):
                    acc += x[r] * A[c, code, a, r]
                U[c, i, a] = acc
        if not with_extra:
            continue
        # ---- the geometry priors: the units valid and finite
        ecode = 0
        for k in range(m):
            ui = unit_idx[k]
            f0, f1, f2 = f[i, ui, 0], f[i, ui, 1], f[i, ui, 2]
            s2 = (f0 * f0 + f2 * f2) + f1 * f1          # numpy's einsum order
            ok[k] = np.isfinite(s2) and (valid[i, ui] if has_valid else True)
            n2[k] = s2 if ok[k] else 0.0
            if ok[k]:
                ecode |= 1 << k
                for a in range(3):
                    fs[k, a] = R[k, a, 0] * f0 + R[k, a, 1] * f1 + R[k, a, 2] * f2
        for c in range(nq):
            mount = 0.0
            ww = 0.0
            kmax = 0.0
            for k in range(m):
                w2 = W[c, ecode, k] * W[c, ecode, k]
                mount += w2 * n2[k]
                ww += w2
                if ok[k] and dist_m[c, k] > 1e-3:    # |R_k f_k - u| / |p_k - x|: the size of K
                    e0 = fs[k, 0] - U[c, i, 0]
                    e1 = fs[k, 1] - U[c, i, 1]
                    e2 = fs[k, 2] - U[c, i, 2]
                    ke = math.sqrt((e0 * e0 + e2 * e2) + e1 * e1) / dist_m[c, k]
                    if ke != ke or kmax != kmax:     # np.maximum: a NaN wins
                        kmax = np.nan
                    elif ke > kmax:
                        kmax = ke
            kk = _nan_to_num(kmax)
            EV[c, i] = _nan_to_num(mount * mount_var + kk * kk * (ww * pos_var_m2 + offset_m[c] ** 2))


@njit(error_model="numpy")
def iir_rows(b, a, x, z, y):
    """``y, z = scipy.signal.lfilter(b, a, x, axis=0, zi=z)`` for x (N, 3), in place: z (order, 3) the
    filter state in and out, y (N, 3) written.  The same operations in the same order as scipy's
    direct form II transposed (coefficients over a[0], then per sample ``y = z0 + b0 x``,
    ``z_k = (z_{k+1} + b_{k+1} x) - a_{k+1} y``, the last ``b x - a y``): the same bits."""
    order = z.shape[0]
    bn = b / a[0]
    an = a / a[0]
    for c in range(x.shape[1]):
        for i in range(x.shape[0]):
            xi = x[i, c]
            yi = z[0, c] + bn[0] * xi
            for k in range(order - 1):
                z[k, c] = z[k + 1, c] + xi * bn[k + 1] - yi * an[k + 1]
            z[order - 1, c] = xi * bn[order] - yi * an[order]
            y[i, c] = yi
