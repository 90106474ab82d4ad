"""The gravity method's motion variance (:meth:`accmocap.methods.gravity.GravityMethod._motion_var`)
in one compiled pass over the samples (optional numba, ``accmocap._jit``).

The numpy code in ``gravity.py`` is the reference: this kernel computes the same per-joint terms
(the norm term ``(|f| - 1)^2``, the rotational term from the reading direction's low-passed second
difference, the causal exponential mean, the 99.9 % gate, the noise share and the mounting prior) in
the same order per sample, with the filters' states carried in and out.  It exists because the numpy
form is two dozen small array calls per joint and chunk: one frame of ``fullbody`` took 1.7 ms there.
``tests/test_motion_kernel.py`` checks the two agree to 1e-12 (relative) on random inputs, chunked.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit

__all__ = ["motion_var_kernel"]


@njit
def motion_var_kernel(f, ok_in, R_su, square, seg_ptr, seg_idx, noise_var_unit, mount_var,
                      mean0, start, w, gate_k, rot_on, filt_on, sos, zi, d_last, has_d_last, dt, gain2, rot_w,
                      var_out, last_out, zi_out, d_out):
    """Per joint j (J = len(seg_ptr) - 1) and sample i (N = f.shape[0]):

    - ``f`` (N, K, 3) g (float64, or float32: read as such, the arithmetic float64), ``ok_in`` (N, K)
      bool, ``R_su`` (K, 3, 3), ``square`` (units square to their segments: no rotation),
      ``seg_idx[seg_ptr[j]:seg_ptr[j+1]]`` the units of joint j's segment;
    - ``noise_var_unit`` (K,) g^2 per axis, ``mount_var`` (sin of the mounting sd)^2;
    - ``mean0`` (J,) the exponential mean before this chunk, ``start`` 1 where the first sample only
      starts it, ``w`` its weight, ``gate_k`` the gate in noise variances;
    - rotational term (``rot_on``): ``sos`` (S, 6) sections, ``zi`` (S, J, 2, 3) their state
      in (set), ``d_last`` (J, 3) the last direction before this chunk (``has_d_last``), ``dt`` s,
      ``gain2`` the filter's white-noise gain, ``rot_w`` (J,) ``rot_share * (lever / g)^2``; without a
      time step yet (``filt_on`` False: a first chunk of one frame) the direction is only followed;

    writes ``var_out`` (J, N) g^2, ``last_out`` (J,) the mean's last value, ``zi_out`` (S, J, 2, 3)
    and ``d_out`` (J, 3) (the last direction)."""
    n = f.shape[0]
    nj = seg_ptr.shape[0] - 1
    ns = sos.shape[0]
    dt4 = dt ** 4
    for j in range(nj):
        a, b = seg_ptr[j], seg_ptr[j + 1]
        nu = b - a
        nv = 0.0
        for m in range(a, b):
            nv += noise_var_unit[seg_idx[m]]
        nv = nv / nu if nu > 0 else 0.0
        gate = nv * gate_k
        prev_ema = mean0[j]      # (start = 1: set from the first sample's norm term below)
        # the direction held over bad samples: the last good one before (this chunk or the state's)
        have_d = has_d_last
        dx, dy, dz = d_last[j, 0], d_last[j, 1], d_last[j, 2]
        if not has_d_last:   # no direction before this chunk: the first good row of the chunk (or zeros)
            dx = dy = dz = 0.0
        for s in range(ns):
            for c in range(3):
                zi_out[s, j, 0, c] = zi[s, j, 0, c]
                zi_out[s, j, 1, c] = zi[s, j, 1, c]
        for i in range(n):
            cnt = 0
            esum = 0.0
            ux = uy = uz = 0.0
            for m in range(a, b):
                k = seg_idx[m]
                # (float32 readings: float64 from here; numba keeps float() of a float32 a float32)
                fx, fy, fz = np.float64(f[i, k, 0]), np.float64(f[i, k, 1]), np.float64(f[i, k, 2])
                e = (math.sqrt(fx * fx + fy * fy + fz * fz) - 1.0) ** 2
                if ok_in[i, k] and math.isfinite(e):
                    cnt += 1
                    esum += e
                    if rot_on:
                        if square:
                            ux += fx
                            uy += fy
                            uz += fz
                        else:
                            ux += R_su[k, 0, 0] * fx + R_su[k, 0, 1] * fy + R_su[k, 0, 2] * fz
                            uy += R_su[k, 1, 0] * fx + R_su[k, 1, 1] * fy + R_su[k, 1, 2] * fz
                            uz += R_su[k, 2, 0] * fx + R_su[k, 2, 1] * fy + R_su[k, 2, 2] * fz
            c1 = cnt if cnt > 1 else 1
            E = esum / c1
            mv = mount_var / c1
            if rot_on:
                nrm = math.sqrt(ux * ux + uy * uy + uz * uz)
                if cnt > 0 and nrm > 0.1:
                    dx, dy, dz = ux / nrm, uy / nrm, uz / nrm
                    have_d = True
                elif not have_d:
                    # before any good direction: the first good one of the chunk (found ahead), or zeros
                    have_d = True
                    dx = dy = dz = 0.0
                    for i2 in range(i + 1, n):
                        c2 = 0
                        vx = vy = vz = 0.0
                        for m in range(a, b):
                            k = seg_idx[m]
                            gx, gy, gz = np.float64(f[i2, k, 0]), np.float64(f[i2, k, 1]), np.float64(f[i2, k, 2])
                            e2 = (math.sqrt(gx * gx + gy * gy + gz * gz) - 1.0) ** 2
                            if ok_in[i2, k] and math.isfinite(e2):
                                c2 += 1
                                if square:
                                    vx += gx
                                    vy += gy
                                    vz += gz
                                else:
                                    vx += R_su[k, 0, 0] * gx + R_su[k, 0, 1] * gy + R_su[k, 0, 2] * gz
                                    vy += R_su[k, 1, 0] * gx + R_su[k, 1, 1] * gy + R_su[k, 1, 2] * gz
                                    vz += R_su[k, 2, 0] * gx + R_su[k, 2, 1] * gy + R_su[k, 2, 2] * gz
                        n2 = math.sqrt(vx * vx + vy * vy + vz * vz)
                        if c2 > 0 and n2 > 0.1:
                            dx, dy, dz = vx / n2, vy / n2, vz / n2
                            break
                # the first direction of a run without a state only starts the filter (output 0)
                if not filt_on:
                    r2 = 0.0
                elif i == 0 and not has_d_last:
                    r2 = 0.0
                    # start the sections at rest on this direction (zi given for a unit signal)
                    for s in range(ns):
                        zi_out[s, j, 0, 0] = zi[s, j, 0, 0] * dx
                        zi_out[s, j, 0, 1] = zi[s, j, 0, 0] * dy
                        zi_out[s, j, 0, 2] = zi[s, j, 0, 0] * dz
                        zi_out[s, j, 1, 0] = zi[s, j, 1, 0] * dx
                        zi_out[s, j, 1, 1] = zi[s, j, 1, 0] * dy
                        zi_out[s, j, 1, 2] = zi[s, j, 1, 0] * dz
                else:
                    y2 = 0.0
                    for c in range(3):
                        x = dx if c == 0 else (dy if c == 1 else dz)
                        for s in range(ns):
                            y = sos[s, 0] * x + zi_out[s, j, 0, c]
                            zi_out[s, j, 0, c] = sos[s, 1] * x - sos[s, 4] * y + zi_out[s, j, 1, c]
                            zi_out[s, j, 1, c] = sos[s, 2] * x - sos[s, 5] * y
                            x = y
                        y2 += x * x
                    a2 = y2 / dt4 - 2.0 * gain2 / dt4 * (nv / c1)
                    if a2 < 0.0:
                        a2 = 0.0
                    r2 = rot_w[j] * a2
                e_norm = E
                E = E + r2
            else:
                e_norm = E
            if i < start:        # the mean starts at the first sample's norm term
                prev_ema = e_norm
                m_ema = prev_ema
            else:
                m_ema = w * E + (1.0 - w) * prev_ema
            prev_ema = m_ema
            mg = m_ema
            if E > gate and E > mg:
                mg = E
            v = mg - nv
            var_out[j, i] = (v if v > 0.0 else 0.0) + mv
        last_out[j] = prev_ema
        d_out[j, 0], d_out[j, 1], d_out[j, 2] = dx, dy, dz
