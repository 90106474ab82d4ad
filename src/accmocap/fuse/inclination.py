"""A single unit's inclination from its gyroscope and accelerometer, causal.

The idea of VQF (Laidig and Seel, *Information Fusion* 91, 2023), reduced to inclination:
gravity is constant in an inertial frame and motion acceleration averages out there, so the
accelerometer is low-pass filtered in a frame that follows the gyroscope, not in the unit's own.
Per sample, with the bias-corrected rate ``w = omega - b`` and step ``dt``:

1. **integrate** the gyroscope: ``q_I_unit <- q_I_unit * Exp(w dt)``, ``w`` the sample ending the
   step (``rate_sample="interval"``, a real gyroscope's filtered output, VQF's convention) or the
   mean of the step's two end samples (``"instant"``: rates at their moments, as the simulator
   writes them; trapezoid), ``q_I_unit`` a quaternion from the unit's
   frame to an "inertial" frame I, which drifts only as the gyroscope's remaining bias does);
2. **low-pass** the specific force in I (``R_I_unit f``) with a second-order Butterworth filter of
   cut-off ``sqrt(2) / (2 pi tau_acc_s)`` (bilinear transform at the current step; VQF's choice);
   at rest (below) it is also pulled towards the current reading with time constant ``tau_rest_s``;
3. "up" in the unit frame is ``R_I_unit^T a_I / |a_I|``;
4. **rest and bias**: rest is ``rest_time_s`` of a quiet gyroscope and accelerometer (each within
   ``rest_rate_dps`` and ``rest_acc_g`` of its own first-order low-pass, time constant
   ``rest_lp_s``), a low-passed rate below ``bias_max_dps`` and ``||f| - 1 g| < rest_acc_g``; then the
   gyroscope reads its bias: ``b <- b + (dt / tau_bias_s) (omega - b)``.  A steady turn slower than
   ``bias_max_dps`` would pass for bias (as in any rest detector); the bias is not learnt in motion.

The low-pass lags only the drift of I (bias error times ``tau``); a sustained acceleration of the
whole unit in one direction (longer than ``tau``) tilts it, as it would any accelerometer.

State (plain numbers, no pickles): ``q`` (4,), ``a_I`` (3,) and the filter's ``z1``, ``z2`` (3,
each), ``bias_radps`` (3,), ``rest_s``, the rest test's low-passes ``w_lp``, ``f_lp``, the last rate
``w_prev``, ``last_time_s``.  Batch is one chunk, streaming many: :meth:`InclinationFilter.step` over a split
run, the state carried, gives the unsplit run's numbers exactly (``tests/test_gyro_inclination.py``).

Offline, :meth:`InclinationFilter.smooth` does steps 1-3 over a whole run with a given bias and the
low-pass run forward then backward (zero phase), as VQF's offline variant does
(``accmocap.methods.imu.ImuMethod.smooth`` finds the bias).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import AccmocapError
from ..errors import InclinationParamsError  # noqa: F401 (defined in errors.py, importable here too)

__all__ = ["InclinationParams", "InclinationFilter", "InclinationParamsError"]


def _rotate_by(qw, qx, qy, qz, wx, wy, wz, rate, th):
    """``q * Exp(w dt)`` normalised: the unit quaternion ``q`` turned by the body-frame rotation of
    angle ``th = |w| dt`` (rad) about ``w`` (rad/s; ``rate = |w| > 0``).  Plain floats: it runs once per
    sample inside the filters' loops."""
    h = 0.5 * th
    c, s_ = math.cos(h), math.sin(h) / rate
    dw, dx, dy, dz = c, wx * s_, wy * s_, wz * s_
    qw, qx, qy, qz = (qw * dw - qx * dx - qy * dy - qz * dz, qw * dx + qx * dw + qy * dz - qz * dy,
                      qw * dy - qx * dz + qy * dw + qz * dx, qw * dz + qx * dy - qy * dx + qz * dw)
    nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return qw / nq, qx / nq, qy / nq, qz / nq


@dataclass(frozen=True)
class InclinationParams:
    """Settings of :class:`InclinationFilter` (seconds, g, deg/s as named)."""

    tau_acc_s: float = 3.0       # low-pass time constant of the specific force in the inertial frame
    tau_rest_s: float = 0.5      # at rest: a first-order pull towards the reading, this time constant
    rest_rate_dps: float = 2.0   # the rate within this of its low-pass (and f within rest_acc_g of its own)
    rest_acc_g: float = 0.03
    rest_lp_s: float = 0.5       # time constant of those low-passes
    bias_max_dps: float = 5.0    # a low-passed rate above this is motion, not bias
    rest_time_s: float = 1.0     # rest lasting this long before the bias is learnt
    tau_bias_s: float = 1.0      # time constant of the bias estimate at rest
    rate_sample: str = "interval"  # a rate sample is the mean over the step ending at it, or "instant"

    def __post_init__(self):
        if self.rate_sample not in ("interval", "instant"):
            raise InclinationParamsError(f"inclination parameter rate_sample must be 'interval' (a real gyroscope's "
                                         f"sample: the mean rate over the step ending at it) or 'instant' (the rate "
                                         f"at that moment, as the simulator writes it), got {self.rate_sample!r}")
        for name, v in self.__dict__.items():
            if name == "rate_sample":
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InclinationParamsError(f"inclination parameter {name} must be a positive number, got {v!r}")


class InclinationFilter:
    """Causal gyroscope + accelerometer inclination of one unit (see the module docstring)."""

    def __init__(self, params: InclinationParams | None = None):
        self.params = params or InclinationParams()

    def init_state(self) -> dict:
        return {"q": [1.0, 0.0, 0.0, 0.0], "a_I": None, "z1": None, "z2": None, "bias_radps": [0.0, 0.0, 0.0],
                "rest_s": 0.0, "w_lp": None, "f_lp": None, "w_prev": None, "last_time_s": None}

    def step(self, state: dict, time_s, f_g, omega_radps, rest_out=None):
        """One chunk: ``time_s`` (N,) s, ``f_g`` (N, 3) g, ``omega_radps`` (N, 3) rad/s (unit frame)
        -> ``(up (N, 3) unit vectors in the unit frame, bias (N, 3) rad/s, next state)``.
        ``state`` is not modified.  ``rest_out``: an optional (N,) bool array that receives, per
        sample, whether the rest test held (the bias was learnt there); it changes nothing else."""
        p = self.params
        t = np.asarray(time_s, float).tolist()
        F = np.asarray(f_g, float).tolist()
        W = np.asarray(omega_radps, float).tolist()
        n = len(t)
        up_out, b_out = np.empty((n, 3)), np.empty((n, 3))
        qw, qx, qy, qz = state["q"]
        aI = None if state["a_I"] is None else list(state["a_I"])
        z1 = None if state["z1"] is None else list(state["z1"])
        z2 = None if state["z2"] is None else list(state["z2"])
        fc = math.sqrt(2.0) / (2 * math.pi * p.tau_acc_s)
        coef_dt, coef = None, None
        bx, by, bz = state["bias_radps"]
        rest = float(state["rest_s"])
        last = state["last_time_s"]
        rest_rate = math.radians(p.rest_rate_dps)
        bias_max = math.radians(p.bias_max_dps)
        w_lp = None if state["w_lp"] is None else list(state["w_lp"])
        f_lp = None if state["f_lp"] is None else list(state["f_lp"])
        w_prev = None if state["w_prev"] is None else list(state["w_prev"])
        instant = p.rate_sample == "instant"
        for i in range(n):
            fx, fy, fz = F[i]
            dt = 0.0 if last is None else t[i] - last
            last = t[i]
            # "interval": the sample is the mean rate over the step ending at it (a real gyroscope's
            # filtered output; VQF's convention); "instant": the rate at that moment, so the step turns
            # by the mean of its two ends (trapezoid; one end alone drifts by O(dt) in 2-3-D motion)
            px, py, pz = W[i] if (w_prev is None or not instant) else w_prev
            w_prev = W[i]
            wx = 0.5 * (W[i][0] + px) - bx
            wy = 0.5 * (W[i][1] + py) - by
            wz = 0.5 * (W[i][2] + pz) - bz
            rate = math.sqrt(wx * wx + wy * wy + wz * wz)
            th = rate * dt
            if th > 0:     # q <- q * Exp(w dt): right-multiply by the body-frame increment
                qw, qx, qy, qz = _rotate_by(qw, qx, qy, qz, wx, wy, wz, rate, th)
            # rotation matrix R_I_unit of q
            r00 = 1 - 2 * (qy * qy + qz * qz)
            r01 = 2 * (qx * qy - qw * qz)
            r02 = 2 * (qx * qz + qw * qy)
            r10 = 2 * (qx * qy + qw * qz)
            r11 = 1 - 2 * (qx * qx + qz * qz)
            r12 = 2 * (qy * qz - qw * qx)
            r20 = 2 * (qx * qz - qw * qy)
            r21 = 2 * (qy * qz + qw * qx)
            r22 = 1 - 2 * (qx * qx + qy * qy)
            gx = r00 * fx + r01 * fy + r02 * fz
            gy = r10 * fx + r11 * fy + r12 * fz
            gz = r20 * fx + r21 * fy + r22 * fz
            na = math.sqrt(fx * fx + fy * fy + fz * fz)
            ox, oy, oz = W[i]
            if w_lp is None:
                w_lp, f_lp = [ox, oy, oz], [fx, fy, fz]
            else:
                kr = min(dt / p.rest_lp_s, 1.0) if dt > 0 else 0.0
                w_lp = [w_lp[0] + kr * (ox - w_lp[0]), w_lp[1] + kr * (oy - w_lp[1]), w_lp[2] + kr * (oz - w_lp[2])]
                f_lp = [f_lp[0] + kr * (fx - f_lp[0]), f_lp[1] + kr * (fy - f_lp[1]), f_lp[2] + kr * (fz - f_lp[2])]
            quiet = (math.sqrt((ox - w_lp[0]) ** 2 + (oy - w_lp[1]) ** 2 + (oz - w_lp[2]) ** 2) < rest_rate
                     and math.sqrt((fx - f_lp[0]) ** 2 + (fy - f_lp[1]) ** 2 + (fz - f_lp[2]) ** 2) < p.rest_acc_g
                     and math.sqrt(w_lp[0] ** 2 + w_lp[1] ** 2 + w_lp[2] ** 2) < bias_max
                     and abs(na - 1.0) < p.rest_acc_g)
            rest = rest + dt if quiet else 0.0
            at_rest = rest >= p.rest_time_s
            if rest_out is not None:
                rest_out[i] = at_rest and dt > 0
            if aI is None:
                aI, z1, z2 = [gx, gy, gz], None, None
            elif dt > 0:
                if dt != coef_dt:     # Butterworth biquad for this step (bilinear transform)
                    K = math.tan(math.pi * min(fc * dt, 0.49))
                    nrm = 1.0 / (1.0 + math.sqrt(2.0) * K + K * K)
                    b0 = K * K * nrm
                    coef = (b0, 2 * b0, b0, 2 * (K * K - 1) * nrm, (1 - math.sqrt(2.0) * K + K * K) * nrm)
                    coef_dt = dt
                b0, b1, b2, a1, a2 = coef
                if z1 is None:        # start at the steady state of the first value
                    z1 = [(1 - b0) * v for v in aI]
                    z2 = [(b2 - a2) * v for v in aI]
                x = (gx, gy, gz)
                for j in range(3):
                    y = b0 * x[j] + z1[j]
                    z1[j] = b1 * x[j] - a1 * y + z2[j]
                    z2[j] = b2 * x[j] - a2 * y
                    aI[j] = y
                if at_rest:           # nothing moves: follow the accelerometer faster (tau_rest_s)
                    kr = min(dt / p.tau_rest_s, 1.0)
                    for j in range(3):
                        aI[j] += kr * (x[j] - aI[j])
                        z1[j], z2[j] = (1 - b0) * aI[j], (b2 - a2) * aI[j]   # the filter at rest there
            # up in the unit frame: R^T a_I / |a_I|
            ux = r00 * aI[0] + r10 * aI[1] + r20 * aI[2]
            uy = r01 * aI[0] + r11 * aI[1] + r21 * aI[2]
            uz = r02 * aI[0] + r12 * aI[1] + r22 * aI[2]
            nu = math.sqrt(ux * ux + uy * uy + uz * uz) or 1.0
            up_out[i] = (ux / nu, uy / nu, uz / nu)
            if at_rest and dt > 0:
                kb = min(dt / p.tau_bias_s, 1.0)
                bx += kb * (W[i][0] - bx)
                by += kb * (W[i][1] - by)
                bz += kb * (W[i][2] - bz)
            b_out[i] = (bx, by, bz)
        new = {"q": [qw, qx, qy, qz], "a_I": None if aI is None else list(aI),
               "z1": None if z1 is None else list(z1), "z2": None if z2 is None else list(z2),
               "bias_radps": [bx, by, bz], "rest_s": rest, "w_lp": None if w_lp is None else list(w_lp),
               "f_lp": None if f_lp is None else list(f_lp), "w_prev": None if w_prev is None else list(w_prev),
               "last_time_s": last}
        return up_out, b_out, new

    def run(self, time_s, f_g, omega_radps):
        """Batch: the whole recording as one chunk; returns ``(up, bias)``."""
        up, b, _ = self.step(self.init_state(), time_s, f_g, omega_radps)
        return up, b

    def smooth(self, time_s, f_g, omega_radps, bias_radps):
        """Offline (acausal), one run without gaps: ``time_s`` (N,) s increasing, ``f_g`` (N, 3) g,
        ``omega_radps`` (N, 3) rad/s and a bias estimate ``bias_radps`` (N, 3) rad/s per sample (unit
        frame) -> "up" (N, 3) unit vectors in the unit frame.

        The gyroscope, less the given bias, is integrated as in :meth:`step` (same ``rate_sample``
        convention; the step ending at sample i uses the bias at i) into ``q_I_unit``; the specific
        force is rotated into I and low-passed there by the same second-order Butterworth run forward
        and then backward in time (zero phase, ``filtfilt``: the drifting frame's lag and the phase of
        the filtered motion acceleration cancel; each pass starts at the steady state of its first
        value; per step the bilinear transform at that step's ``dt``), then rotated back.  No rest
        pull: at rest the two passes average the readings over about ``tau_acc_s`` on both sides."""
        p = self.params
        t = np.asarray(time_s, float)
        W = np.asarray(omega_radps, float) - np.asarray(bias_radps, float)
        F = np.asarray(f_g, float)
        n = len(t)
        if n == 0:
            return np.empty((0, 3))
        if p.rate_sample == "instant":     # trapezoid: the mean of the step's two ends
            W = np.vstack([W[:1], 0.5 * (W[1:] + W[:-1])])
        tl, Wl = t.tolist(), W.tolist()
        Q = np.empty((n, 4))
        qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
        Q[0] = (qw, qx, qy, qz)
        for i in range(1, n):
            dt = tl[i] - tl[i - 1]
            wx, wy, wz = Wl[i]
            rate = math.sqrt(wx * wx + wy * wy + wz * wz)
            th = rate * dt
            if th > 0:     # q <- q * Exp(w dt), as in step
                qw, qx, qy, qz = _rotate_by(qw, qx, qy, qz, wx, wy, wz, rate, th)
            Q[i] = (qw, qx, qy, qz)
        R = _quat_matrix(Q)                                  # (N, 3, 3) R_I_unit
        aI = np.einsum("nij,nj->ni", R, F)
        aI = _butter_pass(t, aI, p.tau_acc_s)                 # forward
        aI = _butter_pass(-t[::-1], aI[::-1], p.tau_acc_s)[::-1]   # and backward: zero phase
        up = np.einsum("nji,nj->ni", R, aI)
        nu = np.linalg.norm(up, axis=1, keepdims=True)
        return up / np.where(nu > 0, nu, 1.0)


def _quat_matrix(Q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of unit quaternions (N, 4) ``w, x, y, z``."""
    w, x, y, z = Q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def _butter_pass(t, x, tau_s):
    """One causal pass of the second-order Butterworth low-pass of :meth:`InclinationFilter.step`
    (cut-off ``sqrt(2) / (2 pi tau_s)``, bilinear transform at each step's ``dt``) over ``x`` (N, 3)
    sampled at increasing ``t`` (N,) s, starting at the steady state of ``x[0]``."""
    fc = math.sqrt(2.0) / (2 * math.pi * tau_s)
    tl, X = t.tolist(), x.tolist()
    n = len(tl)
    out = np.empty((n, 3))
    y = list(X[0])
    out[0] = y
    z1 = z2 = None
    coef_dt, coef = None, None
    for i in range(1, n):
        dt = tl[i] - tl[i - 1]
        if dt <= 0:
            out[i] = y
            continue
        if dt != coef_dt:
            K = math.tan(math.pi * min(fc * dt, 0.49))
            nrm = 1.0 / (1.0 + math.sqrt(2.0) * K + K * K)
            b0 = K * K * nrm
            coef = (b0, 2 * b0, b0, 2 * (K * K - 1) * nrm, (1 - math.sqrt(2.0) * K + K * K) * nrm)
            coef_dt = dt
        b0, b1, b2, a1, a2 = coef
        if z1 is None:
            z1 = [(1 - b0) * v for v in X[0]]
            z2 = [(b2 - a2) * v for v in X[0]]
        xi = X[i]
        for j in range(3):
            yj = b0 * xi[j] + z1[j]
            z1[j] = b1 * xi[j] - a1 * yj + z2[j]
            z2[j] = b2 * xi[j] - a2 * yj
            y[j] = yj
        out[i] = y
    return out
