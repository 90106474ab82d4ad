"""The model-based estimator's steady frames as one compiled loop (numba, :mod:`accmocap._jit`).

After the start-up bank has collapsed (one hypothesis), most frames do the same thing: predict,
inflate by the running NIS, cap the unobservable angles' variance, one cubature update of the
accelerometers with the adapted noise and the robust (Huber) reweighting, the NIS statistics, the
restart and lock-loss counters, the noise adaptation and mismatch variance, the output with its
honest sd, and the comparison with the closed-form monitor.  :func:`steady_run` does exactly those
steps of :meth:`accmocap.estimate.ModelBasedMethod._step`, in the same order, for consecutive frames,
and stops *before* the first frame that needs anything else, leaving it to the Python loop:

* a time gap, or a frame whose step has another ``round(dt, 12)`` (another F, Q);
* a pending restart (inconsistent innovations, lock lost): the restart test calls the closed form;
* a frame whose valid units differ from the pattern the run was entered with, or without any;
* a covariance whose Cholesky factorisation fails (the numpy path repairs it).

Each frame's results are committed only at its end, so a frame the loop gives up on is redone by
the Python path from the same state.  What the run does not cover at all (the method then never
enters it): a free root's translation, ``adapt_process``.  With gyroscopes a frame whose valid
gyroscopes differ from the run's pattern goes to the Python loop too.  For the smoother it writes
each frame's prediction, update and consistency figures into arrays.  The Python path stays the reference: ``tests/test_estimate_jit.py`` checks the two
give the same output (to a stated tolerance) on recordings with restarts and monitor disagreements.

The scalar state travels in a float64 array ``st`` (integers and booleans stored exactly, indices
below); arrays (``x``, ``P``, ``alpha``, ``win``, ``q_good``) are updated in place.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from .fastmodel import _sf_kernel
from .kalman import _bwd, _cho_solve, _fwd

# indices into the scalar state array
T_PREV, K, NIS, DT_REG, DT_REG_SET, BAD, RESTART, LOST, LOST_MON, DIS, RESET_LEFT, N_ALPHA, WIN_I, \
    Q_GOOD_SET = range(14)
N_SCALARS = 14


@njit
def _pymod(a, b):
    """numpy's floating remainder (the sign of the divisor), as ``np.remainder`` computes it."""
    mod = np.fmod(a, b)
    if mod != 0.0:
        if (b < 0.0) != (mod < 0.0):
            mod += b
    else:
        mod = math.copysign(0.0, b)
    return mod


@njit
def _nis3(S, v):
    """``v^T S^-1 v`` of a symmetric positive definite 3x3 block (its Cholesky factor by hand); NaN
    where it is not positive definite."""
    a = S[0, 0]
    if not a > 0:
        return np.nan
    l00 = np.sqrt(a)
    l10 = S[1, 0] / l00
    l20 = S[2, 0] / l00
    b = S[1, 1] - l10 * l10
    if not b > 0:
        return np.nan
    l11 = np.sqrt(b)
    l21 = (S[2, 1] - l20 * l10) / l11
    c = S[2, 2] - l20 * l20 - l21 * l21
    if not c > 0:
        return np.nan
    l22 = np.sqrt(c)
    y0 = v[0] / l00
    y1 = (v[1] - l10 * y0) / l11
    y2 = (v[2] - l20 * y0 - l21 * y1) / l22
    return y0 * y0 + y1 * y1 + y2 * y2


@njit
def _frame(i, t, f_row, x, P, F, Q, st, alpha, win, q_good, idx, R0, R0_chol_T, sf, consts, unobs, alpha_max,
           P0_inv, chi2_rec_m, chi2_lock, chi2_cons, chi2_rest_m, mon_on, q_cf, sd_cf, usable, e_static,
           valid_row, joint_dof_mask, q_out, sd_out, flags_out, flag_bits, rec_on, rec_xp, rec_Pp, rec_x, rec_P,
           rec_diag, gy, Fs):
    """One steady frame; returns False (nothing changed) where the Python path must do it.  With
    ``rec_on``, the frame's prediction (``rec_xp``, ``rec_Pp``), update (``rec_x``, ``rec_P``) and
    ``rec_diag`` = (nis_m, nis, inconsistent) are written at row ``i`` (for the smoother)."""
    (parent, origin, off, nax, axes, useg, upos, uRT, g_hat, inv_g0) = sf
    d = int(consts[0])
    n = x.shape[0]
    gap_frames = consts[1]
    nis_gate = consts[2]
    max_inflate = consts[3]
    cap_var = consts[4]
    moving_root = consts[5] != 0.0
    estimate_bias = consts[6] != 0.0
    b0 = int(consts[7])
    adapt = consts[8] != 0.0
    robust_gate = consts[9]
    raw_weight = consts[10]
    nis_memory = consts[11]
    recover_frames = int(consts[12])
    noise_memory_s = consts[13]
    W = int(consts[14])
    honest = consts[15] != 0.0
    mon_sigma = consts[16]
    persist = int(consts[17])
    lock_frames = int(consts[18])
    flag_reset = flag_bits[0]
    flag_disagree = flag_bits[1]
    (gyro_on, om, _gvalid, _gpat, gsel, gu, g0, g1, gyro_var, gyro_rel) = gy
    k_g = gsel.shape[0] if gyro_on else 0

    # ---- the checks that send the frame to the Python path
    dt = t - st[T_PREV]
    gap = gap_frames > 0 and st[DT_REG_SET] != 0.0 and dt > gap_frames * st[DT_REG]
    if gap:
        return False
    lost = st[LOST] != 0.0
    lost_mon = st[LOST_MON] != 0.0
    dis = int(st[DIS])
    lost_now = lost_mon or (lost and ((not mon_on) or dis > 0))
    if st[RESTART] != 0.0 or lost_now:
        return False
    dt_reg = st[DT_REG]
    dt_reg_set = st[DT_REG_SET] != 0.0
    if dt > 0:
        dt_reg = dt
        dt_reg_set = True

    # ---- prediction
    # F P F^T + Q over F's nonzeros (F is the identity plus the constant-acceleration blocks)
    (f_ptr, f_col, f_val) = Fs
    xp = np.zeros(n)
    FP = np.zeros((n, n))
    for r in range(n):
        for q in range(f_ptr[r], f_ptr[r + 1]):
            k = f_col[q]
            fv = f_val[q]
            xp[r] += fv * x[k]
            for cc in range(n):
                FP[r, cc] += fv * P[k, cc]
    Pp = Q.copy()
    for cc in range(n):
        for q in range(f_ptr[cc], f_ptr[cc + 1]):
            k = f_col[q]
            fv = f_val[q]
            for r in range(n):
                Pp[r, cc] += FP[r, k] * fv
    nis = st[NIS]
    if nis_gate > 0 and nis > nis_gate:
        c = min(nis / nis_gate, max_inflate)
        if gyro_on and g1 > g0:
            # not the gyroscope biases: slow random walks the readings barely see (as the Python loop)
            scg = np.sqrt(c)
            for r in range(n):
                for cc in range(n):
                    fr = scg if r < g0 else 1.0
                    fc = scg if cc < g0 else 1.0
                    Pp[r, cc] = Pp[r, cc] * fr * fc
        else:
            Pp = Pp * c
    if unobs.shape[0] > 0:
        big = False
        sc = np.ones(n)
        for u in unobs:
            v = Pp[u, u]
            if v > cap_var:
                big = True
                sc[u] = np.sqrt(cap_var / max(v, 1e-300))
        if big:
            for r in range(n):
                for cc in range(n):
                    Pp[r, cc] = Pp[r, cc] * sc[r] * sc[cc]

    # ---- the measurement noise (adapted per unit, never below nominal)
    k_u = idx.shape[0]
    ma = 3 * k_u
    m = ma + 3 * k_g
    R0 = R0.copy()
    R0_chol_T = R0_chol_T.copy()
    if k_g > 0 and gyro_rel > 0:
        # scale and axis errors: a gyroscope noise proportional to the rate (the reading's magnitude)
        for j in range(k_g):
            w0 = om[i, gsel[j], 0]
            w1 = om[i, gsel[j], 1]
            w2 = om[i, gsel[j], 2]
            gv = gyro_var + (gyro_rel * np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)) ** 2
            for r in range(3):
                R0[ma + 3 * j + r, ma + 3 * j + r] = gv
                R0_chol_T[ma + 3 * j + r, ma + 3 * j + r] = np.sqrt(gv)
    R = R0.copy()
    Rct = R0_chol_T.copy()
    if adapt:
        any_a = False
        sq = np.ones(m)
        for j in range(k_u):
            a = max(alpha[idx[j]], 1.0)
            if a != 1.0:
                any_a = True
            s = np.sqrt(a)
            sq[3 * j] = s
            sq[3 * j + 1] = s
            sq[3 * j + 2] = s
        if any_a:
            for r in range(m):
                for cc in range(m):
                    R[r, cc] = R0[r, cc] * sq[r] * sq[cc]
                    Rct[r, cc] = R0_chol_T[r, cc] * sq[cc]
    z = np.empty(m)
    for j in range(k_u):
        for r in range(3):
            z[3 * j + r] = f_row[idx[j], r]
    for j in range(k_g):
        for r in range(3):
            z[ma + 3 * j + r] = om[i, gsel[j], r]

    # ---- the cubature points and their readings
    try:
        L = np.linalg.cholesky(Pp)
    except Exception:  # noqa: B902 (numba catches any exception only)
        return False
    sqrt_n = np.sqrt(n)
    n2 = 2 * n
    dX = np.empty((n2, n))
    pts = np.empty((n2 + 1, n))
    for ii in range(n):
        for r in range(n):
            v = L[r, ii] * sqrt_n
            dX[ii, r] = v
            dX[n + ii, r] = -v
            pts[ii, r] = v + xp[r]
            pts[n + ii, r] = -v + xp[r]
    for r in range(n):
        pts[n2, r] = xp[r]
    qa = np.ascontiguousarray(pts[:, :d])
    qda = np.ascontiguousarray(pts[:, d:2 * d])
    qdda = np.ascontiguousarray(pts[:, 2 * d:3 * d])
    if moving_root:
        root = np.ascontiguousarray(pts[:, 3 * d:3 * d + 3])
    else:
        root = np.zeros((n2 + 1, 3))
    K_all = useg.shape[0]
    fz = np.empty((n2 + 1, K_all, 3))
    wz = np.empty((n2 + 1 if gyro_on else 0, K_all, 3))
    _sf_kernel(qa, qda, qdda, root, parent, origin, off, nax, axes, useg, upos, uRT, g_hat, inv_g0, gyro_on, fz, wz)
    Zall = np.empty((n2 + 1, m))
    for p_i in range(n2 + 1):
        for j in range(k_u):
            for r in range(3):
                val = fz[p_i, idx[j], r]
                if estimate_bias:
                    val = val + pts[p_i, b0 + 3 * idx[j] + r]
                Zall[p_i, 3 * j + r] = val
        for j in range(k_g):
            for r in range(3):
                val = wz[p_i, gu[j], r]
                if g1 > g0:
                    val = val + pts[p_i, g0 + 3 * gsel[j] + r]
                Zall[p_i, ma + 3 * j + r] = val
    w = 1.0 / n2
    zm = np.empty(m)
    for j in range(m):
        acc = 0.0
        for ii in range(n2):
            acc += Zall[ii, j]
        zm[j] = acc * w
    dZ = np.empty((n2, m))
    for ii in range(n2):
        for j in range(m):
            dZ[ii, j] = Zall[ii, j] - zm[j]
    Pzz0 = w * (dZ.T @ dZ)
    innov = z - Zall[n2]

    # ---- the robust reweighting (Huber on each unit's own NIS), from the Cholesky factor of S
    S0 = Pzz0 + R
    try:
        c0 = np.linalg.cholesky(S0)
    except Exception:  # noqa: B902 (numba catches any exception only)
        return False
    u0 = _fwd(c0, innov.reshape(m, 1))
    nis_raw = 0.0
    for j in range(m):
        nis_raw += u0[j, 0] * u0[j, 0]
    Ru = R
    Lr_tw = Rct * np.sqrt(2.0 * n)
    over = False
    if robust_gate > 0 and nis_raw > robust_gate:
        scl = np.ones(m)
        for j in range(m // 3):                   # every unit's block, gyroscopes' too
            e = _nis3(S0[3 * j:3 * j + 3, 3 * j:3 * j + 3], innov[3 * j:3 * j + 3])
            if not np.isfinite(e):
                return False
            if e > robust_gate:
                over = True
                s = np.sqrt(e / robust_gate)
                scl[3 * j] = s
                scl[3 * j + 1] = s
                scl[3 * j + 2] = s
        if over:
            Ru = np.empty((m, m))
            for r in range(m):
                for cc in range(m):
                    Ru[r, cc] = R[r, cc] * scl[r] * scl[cc]
            try:
                Lr_tw = np.ascontiguousarray(np.linalg.cholesky(Ru).T) * np.sqrt(2.0 * n)
            except Exception:  # noqa: B902
                return False

    # ---- the gain and the covariance (sigma-point Joseph form)
    Pxz = w * (dX.T @ dZ)
    if over:
        Pzz = Pzz0 + Ru
        try:
            cS = np.linalg.cholesky(Pzz)
        except Exception:  # noqa: B902
            return False
        yv = _fwd(cS, innov.reshape(m, 1))
        eps = 0.0
        for j in range(m):
            eps += yv[j, 0] * yv[j, 0]
    else:
        cS = c0                      # S itself: the noise was not reweighted
        eps = nis_raw
    Kt = _cho_solve(cS, np.ascontiguousarray(Pxz.T))                           # (m, n) = K^T
    x_new = xp + innov @ Kt
    C = np.empty((n2 + m, n))
    C[:n2] = dX - dZ @ Kt
    C[n2:] = Lr_tw @ Kt
    Pn = w * (C.T @ C)
    P_new = 0.5 * (Pn + Pn.T)

    # ---- consistency statistics
    nis_m = min(nis_raw, eps * raw_weight) / m
    if nis_gate > 0:
        nis = nis_memory * nis + (1.0 - nis_memory) * nis_m
    bad = int(st[BAD])
    restart = False
    inconsistent = False
    if recover_frames > 0:
        inconsistent = nis_raw > chi2_rec_m
        bad = bad + 1 if inconsistent else 0
        restart = bad >= recover_frames
    n_alpha = int(st[N_ALPHA])
    have_extra = False
    extra_var = np.zeros(d)
    alpha_new = alpha.copy()
    if adapt:
        dtm = dt_reg if (dt_reg_set and dt_reg != 0.0) else 0.01
        n_eff = min(n_alpha + 1.0, 2.0 * noise_memory_s / dtm)
        thr = 3.0 * np.sqrt(2.0 / (3.0 * n_eff))
        ex = np.empty(k_u)
        ex_max = -np.inf
        for j in range(k_u):
            ex[j] = max(alpha[idx[j]] - 1.0 - thr, 0.0)
            ex_max = max(ex_max, ex[j])
        if ex_max > 1e-3:
            # _mismatch_var: (H^T R_ex^-1 H + P0^-1)^-1, H = Pxz^T P^-1
            scm = np.ones(m)                          # gyroscope rows: no excess noise
            for j in range(k_u):
                s = np.sqrt(ex[j])
                scm[3 * j] = s
                scm[3 * j + 1] = s
                scm[3 * j + 2] = s
            ok = True
            try:
                Hm = _cho_solve(L, Pxz).T
                Rex = np.empty((m, m))
                for r in range(m):
                    for cc in range(m):
                        Rex[r, cc] = R0[r, cc] * scm[r] * scm[cc]
                Rex_inv = np.linalg.inv(Rex)
                Cm = np.linalg.inv(np.ascontiguousarray(Hm.T) @ Rex_inv @ np.ascontiguousarray(Hm) + P0_inv)
            except Exception:  # noqa: B902
                ok = False
            if ok:
                have_extra = True
                for r in range(d):
                    extra_var[r] = max(Cm[r, r], 0.0)
        # _adapt_noise (Sage-Husa, post-fit form)
        ev = R @ _bwd(c0, u0).reshape(m)                    # R S^-1 innov
        SP = _cho_solve(c0, Pzz0)                          # S^-1 Pzz0
        lam = min(math.exp(-dtm / noise_memory_s), n_alpha / (n_alpha + 1.0))
        for j in range(k_u):
            tr_m = 0.0
            tr_r0 = 0.0
            for r in range(3 * j, 3 * j + 3):
                acc = 0.0
                for cc in range(m):
                    acc += Pzz0[r, cc] * SP[cc, r]
                tr_m += ev[r] * ev[r] + Pzz0[r, r] - acc
                tr_r0 += R0[r, r]
            a = alpha[idx[j]]
            cval = min(max(tr_m / tr_r0, 0.0), 16.0 * max(a, 1.0))
            alpha_new[idx[j]] = min(lam * a + (1.0 - lam) * cval, alpha_max[idx[j]])
        n_alpha += 1
    win_i = int(st[WIN_I])
    lost = False
    win_new = win.copy()
    if W > 0:
        win_new[win_i % W, 0] = min(nis_raw, 4.0 * m)
        win_new[win_i % W, 1] = m
        win_i += 1
        if win_i >= W:
            s0 = 0.0
            s1 = 0.0
            for r in range(W):
                s0 += win_new[r, 0]
                s1 += win_new[r, 1]
            lost = s0 > chi2_lock[int(s1)]

    # ---- the output
    q_row = x_new[:d].copy()
    sd_row = np.empty(d)
    for r in range(d):
        vr = P_new[r, r]
        if have_extra:
            vr = vr + extra_var[r]
        sd_row[r] = np.sqrt(max(vr, 0.0))
    if honest:
        scale = max(nis, nis_m) if np.isfinite(nis_m) else nis
        if scale > 1.0:
            f_sc = np.sqrt(scale)
            for r in range(d):
                sd_row[r] *= f_sc
    flag_row = np.zeros(flags_out.shape[1], dtype=np.int64)
    lost_mon = False
    q_good_new = q_good.copy()
    q_good_set = st[Q_GOOD_SET] != 0.0
    set_good_from_mon = False
    if mon_on:
        consistent = True
        if W > 0 and win_i >= W:
            s0 = 0.0
            s1 = 0.0
            for r in range(W):
                s0 += win_new[r, 0]
                s1 += win_new[r, 1]
            consistent = not (s0 > chi2_cons[int(s1)])
        # _compare
        at_rest = False
        any_u = False
        for r in range(d):
            if usable[i, r]:
                any_u = True
        if any_u:
            lim2 = mon_sigma * mon_sigma
            diff = np.empty(d)
            d2 = np.empty(d)
            first = False
            for r in range(d):
                diff[r] = _pymod(q_row[r] - q_cf[i, r] + np.pi, 2 * np.pi) - np.pi
                d2[r] = diff[r] * diff[r]
                if usable[i, r] and d2[r] > lim2 * (sd_row[r] ** 2 + sd_cf[i, r] ** 2):
                    first = True
            if not first:
                dis = 0
            else:
                es = 0.0
                n_valid = 0
                for kk in range(valid_row.shape[0]):
                    if valid_row[kk]:
                        es += e_static[i, kk] / max(alpha_new[kk], 1.0)
                        n_valid += 1
                mm = 3 * n_valid
                at_rest = es <= chi2_rest_m
                wid = np.sqrt(max(1.0, es / mm))
                any_off = False
                off_r = np.zeros(d, dtype=np.bool_)
                sd_c = np.empty(d)
                for r in range(d):
                    sd_c[r] = sd_cf[i, r] * wid
                    if usable[i, r] and d2[r] > lim2 * (sd_row[r] ** 2 + sd_c[r] ** 2):
                        off_r[r] = True
                        any_off = True
                if not any_off:
                    dis = 0
                else:
                    take_cf = not (consistent or dis + 1 < persist)
                    for r in range(d):
                        if off_r[r]:
                            half = 0.5 * diff[r]
                            if take_cf:
                                q_row[r] = q_cf[i, r]
                            sd_row[r] = np.sqrt(half ** 2 + max(sd_row[r], sd_c[r]) ** 2)
                    for ji in range(joint_dof_mask.shape[0]):
                        hit = False
                        for r in range(d):
                            if joint_dof_mask[ji, r] and off_r[r]:
                                hit = True
                        if hit:
                            flag_row[ji] |= flag_disagree
                    dis = dis + 1
        if dis >= max(lock_frames, 1) and at_rest and not consistent:
            lost_mon = True
            dis = 0
            set_good_from_mon = True
    reset_left = int(st[RESET_LEFT])
    if reset_left > 0:
        for ji in range(flag_row.shape[0]):
            flag_row[ji] |= flag_reset
        reset_left -= 1
    if set_good_from_mon:
        for r in range(d):
            q_good_new[r] = q_cf[i, r] if np.isfinite(q_cf[i, r]) else q_row[r]
        q_good_set = True
    if bad == 0 and not lost and not lost_mon:
        q_good_new[:] = q_row
        q_good_set = True

    # ---- commit
    if rec_on:
        rec_xp[i] = xp
        rec_Pp[i] = Pp
        rec_x[i] = x_new
        rec_P[i] = P_new
        rec_diag[i, 0] = nis_m
        rec_diag[i, 1] = nis
        rec_diag[i, 2] = 1.0 if inconsistent else 0.0
    x[:] = x_new
    P[:, :] = P_new
    alpha[:] = alpha_new
    win[:, :] = win_new
    q_good[:] = q_good_new
    q_out[i] = q_row
    sd_out[i] = sd_row
    for ji in range(flag_row.shape[0]):
        flags_out[i, ji] |= flag_row[ji]
    st[T_PREV] = t
    st[K] += 1.0
    st[NIS] = nis
    st[DT_REG] = dt_reg
    st[DT_REG_SET] = 1.0 if dt_reg_set else 0.0
    st[BAD] = bad
    st[RESTART] = 1.0 if restart else 0.0
    st[LOST] = 1.0 if lost else 0.0
    st[LOST_MON] = 1.0 if lost_mon else 0.0
    st[DIS] = dis
    st[RESET_LEFT] = reset_left
    st[N_ALPHA] = n_alpha
    st[WIN_I] = win_i
    st[Q_GOOD_SET] = 1.0 if q_good_set else 0.0
    return True


@njit
def steady_run(i0, time_s, f_g, valid, pattern, fq_ok, x, P, F, Q, st, alpha, win, q_good, idx, R0, R0_chol_T,
               sf, consts, unobs, alpha_max, P0_inv, chi2_rec_m, chi2_lock, chi2_cons, chi2_rest_m, mon_on, q_cf,
               sd_cf, usable, e_static, joint_dof_mask, q_out, sd_out, flags_out, flag_bits, rec_on, rec_xp, rec_Pp,
               rec_x, rec_P, rec_diag, gy):
    """Steady frames from ``i0`` on, while each qualifies; returns the first frame not done."""
    N = time_s.shape[0]
    Kn = valid.shape[1]
    n = F.shape[0]
    # F's nonzeros by row (compressed rows), for the prediction
    nnz = 0
    for r in range(n):
        for c in range(n):
            if F[r, c] != 0.0:
                nnz += 1
    f_ptr = np.zeros(n + 1, dtype=np.int64)
    f_col = np.empty(nnz, dtype=np.int64)
    f_val = np.empty(nnz)
    q = 0
    for r in range(n):
        for c in range(n):
            if F[r, c] != 0.0:
                f_col[q] = c
                f_val[q] = F[r, c]
                q += 1
        f_ptr[r + 1] = q
    Fs = (f_ptr, f_col, f_val)
    i = i0
    while i < N:
        if not fq_ok[i]:
            break
        same = True
        for kk in range(Kn):
            if valid[i, kk] != pattern[kk]:
                same = False
        if gy[0]:
            gvalid = gy[2]
            gpat = gy[3]
            for kk in range(gpat.shape[0]):
                if gvalid[i, kk] != gpat[kk]:
                    same = False
        if not same:
            break
        if not _frame(i, time_s[i], f_g[i], x, P, F, Q, st, alpha, win, q_good, idx, R0, R0_chol_T, sf, consts,
                      unobs, alpha_max, P0_inv, chi2_rec_m, chi2_lock, chi2_cons, chi2_rest_m, mon_on, q_cf, sd_cf,
                      usable, e_static, valid[i], joint_dof_mask, q_out, sd_out, flags_out, flag_bits, rec_on, rec_xp,
                      rec_Pp, rec_x, rec_P, rec_diag, gy, Fs):
            break
        i += 1
    return i
