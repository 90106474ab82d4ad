"""Compiled twin of the measurement-level segment fusion (:func:`accmocap.fuse.fuse_segment` with
``mode="measurement"``) and of the gravity method's pass down the chain, one sample at a time.

The numpy functions are the reference (``tests/test_kernels_jit.py`` checks agreement to 1e-12 on
random inputs away from singular poses).  Per sample and joint this does in one pass what the numpy
path does in some twenty array passes: the inverse-covariance weighted mean of the valid units (the
group constants ``W_u``, ``Q_f`` and ``lambda_min(Q_f)`` come from a table over the valid-unit
patterns, built with the numpy path's own arithmetic: :func:`accmocap.fuse.fusion.group_table`), the
motion variance on every axis, the solve (seed eq. 10-11, 49-51), the analytic Jacobians (eq. 14-17),
``J Q J^T``, the floor and the cap, the flags, the hold of the last angles with data where no unit is
valid, and the reference vector and its covariance carried to the children.

It is written out in one function (:func:`chain_rows`): a compiled call that passes arrays pays a
reference count per array, which cost more than the arithmetic (about 1 us per sample and joint
when this was split into helpers); the helpers left take and return scalars.

Per joint the constants are one row of ``ipc`` (the ``IP_*`` plan entries of
:func:`accmocap.angles._kernels.pack_plan`, then the chain's ``CP_*`` entries) and one row of ``fpc``.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from ..angles._kernels import (FP_C, FP_FTC, FP_HI, FP_LO, FP_PS, IP_AX, IP_D, IP_FIX, IP_FRAMED, IP_I1,
                               IP_I2, IP_I3, IP_IDX0, IP_IDX1, IP_NSUB, IP_ZERO_FIRST, NI, maxz, pick_branch,
                               wrap_lim1)
from ..flags import FLAG_AMBIGUOUS, FLAG_MOTION, FLAG_NO_DATA, FLAG_OUT_OF_LIMITS, FLAG_SINGULAR, FLAG_UNIT_EXCLUDED

_NO_DATA = int(FLAG_NO_DATA)
_SINGULAR = int(FLAG_SINGULAR)
_AMBIGUOUS = int(FLAG_AMBIGUOUS)
_OUT_OF_LIMITS = int(FLAG_OUT_OF_LIMITS)
_UNIT_EXCLUDED = int(FLAG_UNIT_EXCLUDED)
_MOTION = int(FLAG_MOTION)
VAR_CAP_RAD2 = np.pi ** 2 / 3.0
TINY = 1e-300
REG = 1e-12
IN_LIMITS_TOL_RAD = 1e-12

# the chain's entries, after the joint's NI plan entries
CP_PARENT = NI          # index of the joint whose segment is this joint's parent (-1: the world)
CP_NEED_REF = NI + 1    # whether the segment's reference vector is needed (it has children)
CP_OFFSET = NI + 2      # first DOF in q
CP_K = NI + 3           # number of units on the segment
CP_U0 = NI + 4          # first of its units in the unit list
CP_T0 = NI + 5          # first row of its table (2**K rows: one per valid-unit pattern)
NC = NI + 6


def ro(a: np.ndarray) -> np.ndarray:
    """A read-only view of a C-contiguous array: every input of :func:`chain_rows` is passed so,
    whatever the caller's flags, so that one compiled signature serves all callers."""
    if not a.flags.writeable and a.flags.c_contiguous:
        return a
    v = np.ascontiguousarray(a).view()
    v.flags.writeable = False
    return v


def run_chain(ipc, fpc, sing_sin, f, R_su, square, valid, unit_idx, up, Wt, Qft, lamt, ex, has_ex, motion_tol_g,
              prev, has_prev, unobs, ext, uPx, CPx, has_cpx, q_out, sd_out, flags_out, V_out, count_out, norm_out,
              U_out, CU_out, last):
    """:func:`chain_rows` with its inputs as read-only views and its flags as Python scalars."""
    chain_rows(ro(ipc), ro(fpc), float(sing_sin), ro(f), ro(R_su), bool(square), ro(valid), ro(unit_idx), ro(up),
               ro(Wt), ro(Qft), ro(lamt), ro(ex), bool(has_ex), float(motion_tol_g), ro(prev), bool(has_prev),
               ro(unobs), bool(ext), ro(uPx), ro(CPx), bool(has_cpx), q_out, sd_out, flags_out, V_out, count_out,
               norm_out, U_out, CU_out, last)


@njit(error_model="numpy")
def _about(i, f0, f1, f2, t0, t1, t2):
    """:func:`accmocap.angles.solve._angle_about`: (angle about e_i from f to t, |f_perp| |t_perp|)."""
    j = (i + 1) % 3
    k = (i + 2) % 3
    f = (f0, f1, f2)
    t = (t0, t1, t2)
    fj, fk, tj, tk = f[j], f[k], t[j], t[k]
    s = fj * tk - fk * tj
    c = fj * tj + fk * tk
    return math.atan2(s, c), math.sqrt((fj * fj + fk * fk) * (tj * tj + tk * tk))


@njit(error_model="numpy")
def _cross(i, v0, v1, v2):
    """``e_i x v``."""
    if i == 0:
        return 0.0, -v2, v1
    if i == 1:
        return v2, 0.0, -v0
    return -v1, v0, 0.0


@njit(error_model="numpy")
def _rotT(i, c, s, x0, x1, x2):
    """``x @ R_i`` = ``R_i^T x`` for the rotation about e_i with cos c, sin s."""
    x = (x0, x1, x2)
    j = (i + 1) % 3
    k = (i + 2) % 3
    xi, xj, xk = x[i], x[j], x[k]
    oi = xi
    oj = xj * c + xk * s
    ok = xj * (-s) + xk * c
    if i == 0:
        return oi, oj, ok
    if i == 1:
        return ok, oi, oj
    return oj, ok, oi


@njit(error_model="numpy")
def chain_rows(ipc, fpc, sing_sin, f, R_su, square, valid, unit_idx, up, Wt, Qft, lamt, ex, has_ex,
               motion_tol_g, prev, has_prev, unobs, ext, uPx, CPx, has_cpx,
               q_out, sd_out, flags_out, V_out, count_out, norm_out, U_out, CU_out, last):
    """The gravity method's step over N samples (``ext`` False), or one joint's ``fuse_segment``
    (``ext`` True), measurement fusion, sample by sample.

    ipc (J, NC), fpc (J, NF): the joints' rows, parents first; f (N, K, 3) readings (raw: rotated
    here by R_su (K, 3, 3) unless ``square``; float64 or float32, the arithmetic float64 either way:
    every reading meets a float64 at once); valid (N, K); unit_idx: the units of every segment,
    concatenated; up (3,) the root's reference; Wt, Qft, lamt: the fusion table; ex (J, N) the
    isotropic extra variance (g^2) where has_ex; prev (D,) the previous frame's angles where
    has_prev; unobs (D,) bool: reported as NaN.

    Chain (ext False): the parent vector of a root is ``up``, of any other joint its parent's
    reference vector in the same sample; writes q_out, sd_out (N, D), flags_out (N, J) (FLAG_MOTION
    where ``| |v| - 1 | > motion_tol_g``).  One joint (ext True): the parent vector uPx (N, 3) and its
    covariance CPx (N, 3, 3) where has_cpx are given; writes q_out (N, d), V_out (N, d, d), flags_out
    (N, 1), count_out, norm_out (N,) and, where the joint needs its reference, U_out (N, 3) and
    CU_out (N, 3, 3).  Always: last (J, 3) the last angles with data (the next chunk's ``prev``).
    q_out and sd_out may be float32 (the gravity method's ``dtype="float32"``): each value is rounded
    once, as it is written."""
    n = f.shape[0]
    nj = ipc.shape[0]
    kmax = 1
    for j in range(nj):
        kmax = max(kmax, ipc[j, CP_K])
    x = np.zeros((kmax, 3))
    okk = np.zeros(kmax, np.bool_)
    U = np.zeros((nj, 3))            # each segment's reference vector, this sample
    CU = np.zeros((nj, 3, 3))        # and its covariance
    PQ = np.zeros((nj, 3))           # the previous sample's solved angles (branch continuity)
    HP = np.zeros(nj, np.bool_)
    LG = np.zeros((nj, 3))           # the last angles with data (held where none)
    uPr = np.zeros(3)
    CP = np.zeros((3, 3))
    Qf = np.zeros((3, 3))
    cand = np.zeros((2, 3))
    q = np.zeros(3)
    JP = np.zeros((3, 3))
    JS = np.zeros((3, 3))
    T = np.zeros((3, 3))
    Vown = np.zeros((3, 3))
    V = np.zeros((3, 3))
    Mq = np.zeros((3, 3))
    MP = np.zeros((3, 3))
    R = np.zeros((3, 3))
    B = np.zeros((3, 3))
    cu = np.zeros((3, 3))
    g = np.zeros(3)
    sc = np.zeros(3)
    vf = np.zeros(3)
    wv3 = np.zeros(3)
    cosq = np.zeros(3)
    sinq = np.zeros(3)
    for j in range(nj):
        off = ipc[j, CP_OFFSET]
        for r in range(ipc[j, IP_D]):
            PQ[j, r] = prev[off + r]
            LG[j, r] = prev[off + r] if has_prev else 0.0
        HP[j] = has_prev
    for i in range(n):
        for j in range(nj):
            d = ipc[j, IP_D]
            k = ipc[j, CP_K]
            u0 = ipc[j, CP_U0]
            framed = ipc[j, IP_FRAMED] != 0
            need_ref = ipc[j, CP_NEED_REF] != 0
            # ---- the parent's reference vector (and covariance)
            par = ipc[j, CP_PARENT]
            if ext:
                for a in range(3):
                    uPr[a] = uPx[i, a]
                has_cp = has_cpx
                if has_cp:
                    for a in range(3):
                        for b in range(3):
                            CP[a, b] = CPx[i, a, b]
            elif par < 0:
                for a in range(3):
                    uPr[a] = up[a]
                has_cp = False
            else:
                for a in range(3):
                    uPr[a] = U[par, a]
                    for b in range(3):
                        CP[a, b] = CU[par, a, b]
                has_cp = True
            # ---- the units' readings in the segment frame
            for u in range(k):
                ui = unit_idx[u0 + u]
                okk[u] = valid[i, ui]
                if square:
                    for a in range(3):
                        x[u, a] = f[i, ui, a]
                else:
                    for a in range(3):
                        x[u, a] = (R_su[ui, a, 0] * f[i, ui, 0] + R_su[ui, a, 1] * f[i, ui, 1]
                                   + R_su[ui, a, 2] * f[i, ui, 2])
            # ---- fusion: the parent vector at unit length, the valid units' weighted mean
            nrm = math.sqrt(uPr[0] * uPr[0] + uPr[1] * uPr[1] + uPr[2] * uPr[2])
            uP0, uP1, uP2 = uPr[0] / nrm, uPr[1] / nrm, uPr[2] / nrm
            code = 0
            count = 0
            for u in range(k):
                if okk[u] and np.isfinite(x[u, 0]) and np.isfinite(x[u, 1]) and np.isfinite(x[u, 2]):
                    code |= 1 << u
                    count += 1
            none = count == 0
            row = ipc[j, CP_T0] + (1 if none else code)
            if none:     # defined arithmetic: unit 0 "reads" the parent vector (numpy: vv[none, 0] = u_parent)
                code = 1
                for a in range(3):
                    x[0, a] = uPr[a]
            for a in range(3):
                acc = 0.0
                for u in range(k):
                    if (code >> u) & 1:
                        acc += Wt[row, u, a, 0] * x[u, 0] + Wt[row, u, a, 1] * x[u, 1] + Wt[row, u, a, 2] * x[u, 2]
                vf[a] = acc
            v0, v1, v2 = vf[0], vf[1], vf[2]
            lam = lamt[row]
            for a in range(3):
                for b in range(3):
                    Qf[a, b] = Qft[row, a, b]
            if has_ex:
                e = ex[j, i]
                for a in range(3):
                    for b in range(3):
                        Qf[a, b] = Qf[a, b] + e * (1.0 if a == b else 0.0)
                lam = lam + e
            n2P = uP0 * uP0 + uP1 * uP1 + uP2 * uP2
            n2S = v0 * v0 + v1 * v1 + v2 * v2
            # ---- the inputs in the joint's axes frame, un-normalised (Jacobian, gains, fold)
            if framed:
                t10 = uP0 * fpc[j, FP_C] + uP1 * fpc[j, FP_C + 3] + uP2 * fpc[j, FP_C + 6]
                t11 = uP0 * fpc[j, FP_C + 1] + uP1 * fpc[j, FP_C + 4] + uP2 * fpc[j, FP_C + 7]
                t12 = uP0 * fpc[j, FP_C + 2] + uP1 * fpc[j, FP_C + 5] + uP2 * fpc[j, FP_C + 8]
                t20 = v0 * fpc[j, FP_FTC] + v1 * fpc[j, FP_FTC + 3] + v2 * fpc[j, FP_FTC + 6]
                t21 = v0 * fpc[j, FP_FTC + 1] + v1 * fpc[j, FP_FTC + 4] + v2 * fpc[j, FP_FTC + 7]
                t22 = v0 * fpc[j, FP_FTC + 2] + v1 * fpc[j, FP_FTC + 5] + v2 * fpc[j, FP_FTC + 8]
            else:
                t10, t11, t12, t20, t21, t22 = uP0, uP1, uP2, v0, v1, v2
            # ---- the solve (accmocap.angles.solve.solve_joint), normalised then rotated
            nPs = max(math.sqrt(n2P), TINY)
            nSs = max(math.sqrt(n2S), TINY)
            p0, p1, p2 = uP0 / nPs, uP1 / nPs, uP2 / nPs
            s0, s1, s2 = v0 / nSs, v1 / nSs, v2 / nSs
            if framed:
                a0 = p0 * fpc[j, FP_C] + p1 * fpc[j, FP_C + 3] + p2 * fpc[j, FP_C + 6]
                a1 = p0 * fpc[j, FP_C + 1] + p1 * fpc[j, FP_C + 4] + p2 * fpc[j, FP_C + 7]
                a2 = p0 * fpc[j, FP_C + 2] + p1 * fpc[j, FP_C + 5] + p2 * fpc[j, FP_C + 8]
                b0 = s0 * fpc[j, FP_FTC] + s1 * fpc[j, FP_FTC + 3] + s2 * fpc[j, FP_FTC + 6]
                b1 = s0 * fpc[j, FP_FTC + 1] + s1 * fpc[j, FP_FTC + 4] + s2 * fpc[j, FP_FTC + 7]
                b2 = s0 * fpc[j, FP_FTC + 2] + s1 * fpc[j, FP_FTC + 5] + s2 * fpc[j, FP_FTC + 8]
                p0, p1, p2, s0, s1, s2 = a0, a1, a2, b0, b1, b2
            PP = (p0, p1, p2)
            SS = (s0, s1, s2)
            flags = 0
            c3_solve = 0.0
            pick_solve = 0
            i1 = ipc[j, IP_I1]
            if ipc[j, IP_NSUB] == 1:
                q1, mag = _about(i1, s0, s1, s2, p0, p1, p2)
                if mag < sing_sin * sing_sin:
                    flags |= _SINGULAR
                lo, hi = fpc[j, FP_LO], fpc[j, FP_HI]
                xq = wrap_lim1(q1, lo, hi)
                if not maxz(lo - xq) + maxz(xq - hi) <= IN_LIMITS_TOL_RAD:
                    flags |= _OUT_OF_LIMITS
                q[0] = xq
            else:
                i2, i3 = ipc[j, IP_I2], ipc[j, IP_I3]
                idx0, idx1 = ipc[j, IP_IDX0], ipc[j, IP_IDX1]
                c1 = PP[i1]
                c2 = SS[i2]
                s1sq = 1.0 - c1 ** 2
                s2sq = 1 - c2 ** 2
                c3 = math.sqrt(maxz(s1sq - c2 ** 2))
                ww = wv3
                for b in range(2):
                    ww[i1] = c1
                    ww[i2] = c2
                    ww[i3] = c3 * (fpc[j, FP_PS] * (1.0 if b == 0 else -1.0))
                    qa = _about(i1, ww[0], ww[1], ww[2], p0, p1, p2)[0]
                    qb = _about(i2, s0, s1, s2, ww[0], ww[1], ww[2])[0]
                    for r in range(3):
                        cand[b, r] = 0.0
                    cand[b, idx0] = qa
                    cand[b, idx1] = qb
                sin1 = math.sqrt(maxz(s1sq))
                sin2 = math.sqrt(maxz(s2sq))
                if sin1 < sing_sin or sin2 < sing_sin or c3 < sing_sin:
                    flags |= _SINGULAR
                pick, oob, amb = pick_branch(cand, d, fpc[j], PQ[j], HP[j], ipc[j, IP_ZERO_FIRST])
                if oob:
                    flags |= _OUT_OF_LIMITS
                if amb:
                    flags |= _AMBIGUOUS
                for r in range(d):
                    q[r] = cand[pick, r]
                c3_solve = c3
                pick_solve = pick
            for r in range(d):
                PQ[j, r] = q[r]
            HP[j] = True
            # ---- the Jacobians (accmocap.angles.jacobian.angle_jacobian), in the axes frame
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
            idx0, idx1 = ipc[j, IP_IDX0], ipc[j, IP_IDX1]
            # rows of J_hat: (rP0, rS0) for DOF idx0, (rP1, rS1) for DOF idx1
            if ipc[j, IP_NSUB] == 1:
                dP = (1.0 - Pv[i1]) * (1.0 + Pv[i1]) + REG
                dS = (1.0 - Sv[i1]) * (1.0 + Sv[i1]) + REG
                x0, x1, x2 = _cross(i1, P0, P1, P2)
                y0, y1, y2 = _cross(i1, S0, S1, S2)
                rows = ((x0 / dP, x1 / dP, x2 / dP), (-y0 / dS, -y1 / dS, -y2 / dS),
                        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
                nrows = 1
            else:
                i2, i3 = ipc[j, IP_I2], ipc[j, IP_I3]
                ps = fpc[j, FP_PS]
                c1, c2 = Pv[i1], Sv[i2]
                if c3_solve > 1e-8:
                    # the branch's sign of c3 = (R_a1(q1)^T P) . a3: +c3 on the '+' branch, -c3 on the
                    # '-' one; numpy reads it from q (a cos and a sin), which gives the same sign
                    # wherever c3 is well above a roundoff
                    sign = 1.0 if pick_solve == 0 else -1.0
                else:
                    ang = q[idx0]
                    cq, sq = math.cos(ang), math.sin(ang)
                    w0, w1, w2 = _rotT(i1, cq, sq, P0, P1, P2)
                    wv = (w0, w1, w2)
                    sign = 1.0 if ps * wv[i3] >= 0 else -1.0
                s1sq = 1.0 - c1 ** 2
                c3 = sign * math.sqrt(maxz(s1sq - c2 ** 2) + REG)
                dd1 = s1sq + REG
                dd2 = 1.0 - c2 ** 2 + REG
                kk = c1 * c2 / c3
                inv_c3 = 1.0 / c3
                x0, x1, x2 = _cross(i1, P0, P1, P2)
                e1 = (1.0 if i1 == 0 else 0.0, 1.0 if i1 == 1 else 0.0, 1.0 if i1 == 2 else 0.0)
                e2 = (1.0 if i2 == 0 else 0.0, 1.0 if i2 == 1 else 0.0, 1.0 if i2 == 2 else 0.0)
                y0, y1, y2 = _cross(i2, S0, S1, S2)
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
                if has_cp:
                    dot = rp[0] * P0 + rp[1] * P1 + rp[2] * P2
                    JP[r, 0] = (rp[0] - dot * P0) / nPj
                    JP[r, 1] = (rp[1] - dot * P1) / nPj
                    JP[r, 2] = (rp[2] - dot * P2) / nPj
                dot = rs[0] * S0 + rs[1] * S1 + rs[2] * S2
                JS[r, 0] = (rs[0] - dot * S0) / nSj
                JS[r, 1] = (rs[1] - dot * S1) / nSj
                JS[r, 2] = (rs[2] - dot * S2) / nSj
            if framed:   # back from the axes frame: J_P @ C^T, J_S @ (F^T C)^T
                for r in range(d):
                    if has_cp:
                        z0, z1, z2 = JP[r, 0], JP[r, 1], JP[r, 2]
                        for a in range(3):
                            JP[r, a] = z0 * fpc[j, FP_C + 3 * a] + z1 * fpc[j, FP_C + 3 * a + 1] + z2 * fpc[j, FP_C + 3 * a + 2]
                    z0, z1, z2 = JS[r, 0], JS[r, 1], JS[r, 2]
                    for a in range(3):
                        JS[r, a] = (z0 * fpc[j, FP_FTC + 3 * a] + z1 * fpc[j, FP_FTC + 3 * a + 1]
                                    + z2 * fpc[j, FP_FTC + 3 * a + 2])
            for r in range(d):
                if ipc[j, IP_FIX + r]:
                    for a in range(3):
                        JS[r, a] = 0.0
                        JP[r, a] = 0.0
            # ---- V_own = J_S Q_f J_S^T
            for a in range(d):
                for m in range(3):
                    T[a, m] = JS[a, 0] * Qf[0, m] + JS[a, 1] * Qf[1, m] + JS[a, 2] * Qf[2, m]
            for a in range(d):
                for b in range(d):
                    Vown[a, b] = T[a, 0] * JS[b, 0] + T[a, 1] * JS[b, 1] + T[a, 2] * JS[b, 2]
            # ---- the fold of a 2-DOF solution (accmocap.fuse.fusion._fold_flags)
            if ipc[j, IP_NSUB] == 2:
                A1 = (t10, t11, t12)
                A2 = (t20, t21, t22)
                c1 = A1[i1] / math.sqrt(t10 * t10 + t11 * t11 + t12 * t12)
                c2 = A2[ipc[j, IP_I2]] / max(math.sqrt(t20 * t20 + t21 * t21 + t22 * t22), TINY)
                if 1.0 - c1 ** 2 - c2 ** 2 < sing_sin * sing_sin:
                    flags |= _SINGULAR
            # ---- floor lambda_min(Q) |J_k|^2 by the closed-form gains (angle_gain2, parent=False), cap
            m2P = max(n2P, TINY)
            m2S = max(n2S, TINY)
            for r in range(3):
                g[r] = 0.0
            A1 = (t10, t11, t12)
            A2 = (t20, t21, t22)
            if ipc[j, IP_NSUB] == 1:
                Si = A2[i1] / math.sqrt(m2S)
                g[idx0] = 1.0 / (1.0 - Si ** 2 + REG) / m2S
            else:
                c1sq = (A1[i1] / math.sqrt(m2P)) ** 2
                c2sq = (A2[ipc[j, IP_I2]] / math.sqrt(m2S)) ** 2
                c3sq = maxz(1.0 - c1sq - c2sq) + REG
                e2g = 1.0 - c2sq + REG
                k2 = c1sq * c2sq / c3sq
                g[idx0] = e2g / c3sq / m2S
                g[idx1] = (1.0 + k2) / e2g / m2S
            for r in range(d):
                fl = 0.0 if ipc[j, IP_FIX + r] else lam * g[r]
                sc[r] = maxz(fl - Vown[r, r])
            for a in range(d):
                for b in range(d):
                    Vown[a, b] = Vown[a, b] + (1.0 if a == b else 0.0) * sc[b]
            fits = True
            for a in range(d):
                if not Vown[a, a] <= VAR_CAP_RAD2:
                    fits = False
                for b in range(d):
                    if not np.isfinite(Vown[a, b]):
                        fits = False
            if not fits:
                _cap(Vown, d, sc)
            for a in range(d):
                for b in range(d):
                    V[a, b] = Vown[a, b]
            if has_cp:     # V = cap(V_own + J_P C_P J_P^T)
                for a in range(d):
                    for m in range(3):
                        T[a, m] = JP[a, 0] * CP[0, m] + JP[a, 1] * CP[1, m] + JP[a, 2] * CP[2, m]
                for a in range(d):
                    for b in range(d):
                        V[a, b] = Vown[a, b] + (T[a, 0] * JP[b, 0] + T[a, 1] * JP[b, 1] + T[a, 2] * JP[b, 2])
                fits = True
                for a in range(d):
                    if not V[a, a] <= VAR_CAP_RAD2:
                        fits = False
                    for b in range(d):
                        if not np.isfinite(V[a, b]):
                            fits = False
                if not fits:
                    _cap(V, d, sc)
            if count < k:
                flags |= _UNIT_EXCLUDED
            if none:
                for r in range(d):
                    q[r] = LG[j, r]
                for a in range(d):
                    for b in range(d):
                        V[a, b] = VAR_CAP_RAD2 if a == b else 0.0
                        Vown[a, b] = V[a, b]
                flags |= _NO_DATA
            else:
                for r in range(d):
                    LG[j, r] = q[r]
            ng = math.sqrt(n2S)
            # ---- the reference vector u_S = R(q)^T u_P and its covariance (reference_jacobian)
            if need_ref:
                if framed:
                    z0, z1, z2 = t10, t11, t12     # u_P @ C
                else:
                    z0, z1, z2 = uP0, uP1, uP2
                for kq in range(d):
                    cosq[kq] = math.cos(q[kq])
                    sinq[kq] = math.sin(q[kq])
                for kq in range(d):
                    axk = ipc[j, IP_AX + kq]
                    z0, z1, z2 = _rotT(axk, cosq[kq], sinq[kq], z0, z1, z2)
                    c0_, c1_, c2_ = _cross(axk, z0, z1, z2)
                    c0_, c1_, c2_ = -c0_, -c1_, -c2_
                    for r in range(kq + 1, d):
                        axr = ipc[j, IP_AX + r]
                        c0_, c1_, c2_ = _rotT(axr, cosq[r], sinq[r], c0_, c1_, c2_)
                    Mq[0, kq], Mq[1, kq], Mq[2, kq] = c0_, c1_, c2_
                us0, us1, us2 = z0, z1, z2
                if has_cp:     # M_P = (R_1 .. R_m)^T
                    for a in range(3):
                        for b in range(3):
                            MP[a, b] = 0.0
                    _rot_into(ipc[j, IP_AX], cosq[0], sinq[0], MP)
                    for kq in range(1, d):
                        _rot_into(ipc[j, IP_AX + kq], cosq[kq], sinq[kq], R)
                        for a in range(3):
                            y0 = MP[a, 0] * R[0, 0] + MP[a, 1] * R[1, 0] + MP[a, 2] * R[2, 0]
                            y1 = MP[a, 0] * R[0, 1] + MP[a, 1] * R[1, 1] + MP[a, 2] * R[2, 1]
                            y2 = MP[a, 0] * R[0, 2] + MP[a, 1] * R[1, 2] + MP[a, 2] * R[2, 2]
                            MP[a, 0], MP[a, 1], MP[a, 2] = y0, y1, y2
                    for a in range(3):
                        for b in range(a + 1, 3):
                            tmp = MP[a, b]
                            MP[a, b] = MP[b, a]
                            MP[b, a] = tmp
                if framed:      # u = (F^T C) u_c; M_q = (F^T C) M_q_c; M_P = (F^T C) M_P_c C^T
                    F = fpc[j, FP_FTC:FP_FTC + 9]
                    us0, us1, us2 = (F[0] * us0 + F[1] * us1 + F[2] * us2, F[3] * us0 + F[4] * us1 + F[5] * us2,
                                     F[6] * us0 + F[7] * us1 + F[8] * us2)
                    for r in range(d):
                        z0, z1, z2 = Mq[0, r], Mq[1, r], Mq[2, r]
                        Mq[0, r] = F[0] * z0 + F[1] * z1 + F[2] * z2
                        Mq[1, r] = F[3] * z0 + F[4] * z1 + F[5] * z2
                        Mq[2, r] = F[6] * z0 + F[7] * z1 + F[8] * z2
                    if has_cp:
                        C = fpc[j, FP_C:FP_C + 9]
                        for a in range(3):
                            for b in range(3):
                                R[a, b] = F[3 * a] * MP[0, b] + F[3 * a + 1] * MP[1, b] + F[3 * a + 2] * MP[2, b]
                        for a in range(3):
                            for b in range(3):
                                MP[a, b] = R[a, 0] * C[3 * b] + R[a, 1] * C[3 * b + 1] + R[a, 2] * C[3 * b + 2]
                for r in range(d):
                    if ipc[j, IP_FIX + r]:
                        Mq[0, r] = 0.0
                        Mq[1, r] = 0.0
                        Mq[2, r] = 0.0
                # cov_u = M_q V_own M_q^T (+ B C_P B^T, B = M_P + M_q J_P)
                for a in range(3):
                    for m in range(d):
                        acc = 0.0
                        for r in range(d):
                            acc += Mq[a, r] * Vown[r, m]
                        T[a, m] = acc
                for a in range(3):
                    for b in range(3):
                        acc = 0.0
                        for m in range(d):
                            acc += T[a, m] * Mq[b, m]
                        cu[a, b] = acc
                if has_cp:
                    for a in range(3):
                        for b in range(3):
                            acc = 0.0
                            for r in range(d):
                                acc += Mq[a, r] * JP[r, b]
                            B[a, b] = MP[a, b] + acc
                    for a in range(3):
                        for m in range(3):
                            T[a, m] = B[a, 0] * CP[0, m] + B[a, 1] * CP[1, m] + B[a, 2] * CP[2, m]
                    for a in range(3):
                        for b in range(3):
                            cu[a, b] = cu[a, b] + (T[a, 0] * B[b, 0] + T[a, 1] * B[b, 1] + T[a, 2] * B[b, 2])
                U[j, 0], U[j, 1], U[j, 2] = us0, us1, us2
                for a in range(3):
                    for b in range(3):
                        CU[j, a, b] = cu[a, b]
            # ---- outputs
            if ext:
                flags_out[i, j] = flags
                count_out[i] = count
                norm_out[i] = ng
                for r in range(d):
                    q_out[i, r] = q[r]
                    for b in range(d):
                        V_out[i, r, b] = V[r, b]
                if need_ref:
                    for a in range(3):
                        U_out[i, a] = U[j, a]
                        for b in range(3):
                            CU_out[i, a, b] = CU[j, a, b]
            else:
                if abs(ng - 1.0) > motion_tol_g:
                    flags |= _MOTION
                flags_out[i, j] = flags
                off = ipc[j, CP_OFFSET]
                for r in range(d):
                    if unobs[off + r]:
                        q_out[i, off + r] = np.nan
                        sd_out[i, off + r] = np.nan
                    else:
                        q_out[i, off + r] = q[r]
                        sd_out[i, off + r] = np.sqrt(V[r, r])
    for j in range(nj):
        for r in range(3):
            last[j, r] = LG[j, r]


@njit(error_model="numpy")
def _cap(V, d, s):
    """:func:`accmocap.fuse.fusion._cap` of the (d, d) block of V, in place (s: (3,) scratch)."""
    ok = True
    for a in range(d):
        if not V[a, a] <= VAR_CAP_RAD2:
            ok = False
        for b in range(d):
            if not np.isfinite(V[a, b]):
                ok = False
    if ok:
        return
    for a in range(d):
        for b in range(d):
            if not np.isfinite(V[a, b]):
                V[a, b] = VAR_CAP_RAD2
    for a in range(d):
        s[a] = math.sqrt(min(1.0, VAR_CAP_RAD2 / max(V[a, a], 1e-300)))
    for a in range(d):
        for b in range(d):
            V[a, b] = V[a, b] * s[a] * s[b]


@njit(error_model="numpy")
def _rot_into(i, c, s, R):
    """R = the rotation about e_i with cos c, sin s (accmocap.kinematics.rotations.axis_rotation)."""
    for a in range(3):
        for b in range(3):
            R[a, b] = 0.0
    j = (i + 1) % 3
    k = (i + 2) % 3
    R[i, i] = 1.0
    R[j, j] = c
    R[k, k] = c
    R[j, k] = -s
    R[k, j] = s
