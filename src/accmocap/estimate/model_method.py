"""The model-based estimator: a cubature (unscented) Kalman filter over the whole chain.

Every unit is used at once through the Newton-Euler sensor model (seed eq. 38-46), so it needs
none of the seed's assumptions for gravity/motion separation (section V): units need not lie on a
line through the joint, one unit per segment is enough, and the root may accelerate.
``docs/model-based.md`` has the details and the measured accuracy.

State (``n = 3 D [+ 3] [+ 3 K] [+ 15]``), blocked: ``x = [q (D), qd (D), qdd (D), a_root_world (3,
moving_root or a free root), b (3 per unit, estimate_bias), v_c, p_c, m, v, p (3 each, a free
root)]`` in rad, rad/s, rad/s^2, m/s^2, g, m/s, m, m/s^2, m/s and m.

Process model (linear, so the prediction is exact):

* each DOF: constant acceleration driven by white jerk of power spectral density ``jerk_psd``
  (rad^2/s^5): ``F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]``,
  ``Q = psd [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]``;
* root acceleration (``moving_root=True``): a random walk with PSD ``root_accel_psd`` ((m/s^2)^2/s)
  (``root_prior="random-walk"``, the default), or with ``root_prior="centred"`` the free root's prior
  below, the body staying near a centre (no translation reported where the root is not free);
* unit biases (``estimate_bias=True``): random walks with PSD ``bias_psd_g2ps`` (g^2/s);
* a free root (the model's only root joint, ``estimate_translation``): the root acceleration's
  prior says the body stays near a centre, and the reported translation ``p`` is the acceleration
  through a leaky double integration (:func:`_translation_prior`; ``docs/model-based.md``, "Free
  root translation").  No reading depends on ``v_c, p_c, m, v, p``: they are updated by Gaussian
  conditioning on the rest, outside the cubature rule.

Measurement model: the specific force of every valid unit, ``h(x) = f_unit_g(q, qd, qdd, a_root)
[+ b_k]`` (:class:`accmocap.estimate.fastmodel.SpecificForceModel`), with noise covariance
``noise_cov_g2`` per unit (g^2; default ``(5 mg)^2 I``).  Units with ``valid=False`` are left
out of that frame's update; a frame without any valid unit is a prediction only.

The update is the cubature rule (the unscented transform with alpha = 1, beta = 0, kappa = 0):
``2n`` points ``x +- sqrt(n) L e_i`` (``L L^T = P``), weights ``1/(2n)``, evaluated with the
mean ``x`` itself in ONE vectorised call of the sensor model per frame.  The innovation is taken
about ``h(x)`` (not the points' mean, which carries the spread's second-order terms as a fixed
offset), so the true state is a fixed point of exact data at any assumed noise.  The covariance
update is written as a sum of Gram matrices (the sigma-point Joseph form), positive
semi-definite however small the noise; a Cholesky factorisation that still fails from rounding
is repaired with floored eigenvalues (:func:`accmocap.estimate.kalman.cholesky_psd`), never raised.

Start-up: the first frame is initialised from the gravity method's solution (or a grid search
where a segment has no unit) with a Gauss-Newton (MAP) update, and that frame's likelihood
starts the bank; the first ``startup_frames`` run a bank of
filters over joint-rate hypotheses (one frame cannot tell the sign of a rate), which collapses to
the most likely one.  During the bank the output is the most likely hypothesis, with the sd of the
likelihood-weighted mixture, or (``static_startup``) the closed-form solution of the frame where
that frame is consistent with the chain at rest and with the bank (it is exact at rest).
Afterwards a running mean of the normalised innovation squared inflates the predicted covariance
while the innovations are larger than the filter expects (``nis_gate``), and the reported sd is
scaled by that factor (``honest_sd``).

Recovery: after ``recover_frames`` consecutive frames whose innovation exceeds its chi-square
level at ``recover_p`` (e.g. after an instant pose jump), at the first such frame that the
closed-form solution explains as the chain at rest, or at a time gap (more than ``gap_frames``
sample periods) over which the prediction knows less than the start-up prior, the filter restarts
as at start-up (closed form, the branch nearest the last consistent angles, the rate bank); the
frames of a restarted bank carry ``FLAG_AMBIGUOUS``.

Gyroscopes (``docs/model-based.md``, "Gyroscopes"): where ``step``/``smooth`` get ``omega_radps``
(N, K, 3) rad/s, unit frames, the state gains a bias per gyroscope axis (``estimate_gyro_bias``, after
the accelerometer biases, before a free root's translation states) and each frame's gyroscope
readings, ``R_unit_segment R_world_segment^T omega_world_segment(q, qd) [+ b]``
(:meth:`accmocap.estimate.fastmodel.SpecificForceModel.with_gyro`), are stacked after the
accelerometers' in the same update (noise ``gyro_noise_dps`` plus ``gyro_rate_error_pct`` of the
rate); NaN readings leave that unit to its accelerometer.

Observability: DOFs gravity cannot observe (:func:`accmocap.angles.unobservable_dofs`, e.g. a
rotation about the vertical at the root) stay in the state; their rates are seen through the
centripetal and tangential accelerations they cause, but their angle is not: its variance grows
(capped at ``unobservable_sd_cap_deg`` to stay finite) and the angle is reported as NaN with that
standard deviation and ``FLAG_SINGULAR``.  With gyroscopes it is reported: the rotation since the
start, its variance growing with the gyroscope bias drift.

Output per frame: the filtered angles (causal, streams), ``sd_rad`` from the filter covariance
(scaled as above), and joint flags (``FLAG_UNIT_EXCLUDED`` where a unit on the joint's segment
was invalid, ``FLAG_NO_DATA`` for a prediction-only frame, ``FLAG_SINGULAR`` where a DOF's sd
exceeds ``singular_sd_deg``, ``FLAG_OUT_OF_LIMITS`` outside the joint limits, ``FLAG_AMBIGUOUS``
in a restarted bank).  :meth:`ModelBasedMethod.smooth`
adds an offline Rauch-Tung-Striebel pass.

The state is a plain dict of numpy arrays and numbers (``x``, ``P``, ``loglik``, ``t``, ``k``,
``nis``, ``k0``, ``dt``, ``bad``, ``q_good``, ``restart``, ``restarts``; with gyroscopes also
``gyro_units`` and, with an unobservable DOF, ``t_start``); a run
split into chunks with the state carried over equals the unsplit run (the same operations in the
same order; tested to 1e-12).
"""

from __future__ import annotations

import copy
import math
import warnings
from dataclasses import replace

import numpy as np

from ..methods.gravity import GravityMethod, MethodOutput
from ..angles.observability import unobservable_dofs
from ..angles.solve import (FLAG_AMBIGUOUS, FLAG_DISAGREE, FLAG_MOTION, FLAG_NO_DATA, FLAG_OUT_OF_LIMITS,
                           FLAG_RESET, FLAG_SINGULAR, FLAG_UNIT_EXCLUDED)
from ..errors import AccmocapError, ObservabilityWarning, warn
from .._jit import jit_enabled
from ..kinematics.forward import G0_MPS2
from ..model.body import WORLD, BodyModel
from .fastmodel import SpecificForceModel
from .kalman import cholesky_psd, cubature_update, huber_noise, predict
from .kalman import cholesky_psd as _cholesky_psd  # noqa: F401  (the name the tests import)
from .params import EstimatorError, ModelParams
from .policy import RestartPolicy, chi2_isf

__all__ = ["ModelBasedMethod", "EstimatorError", "ModelParams"]

_UNOBS_INIT_VAR = np.radians(0.1) ** 2
"""Prior variance (rad^2) at the first frame of an angle gravity cannot observe, with gyroscopes: the
angle is reported as the rotation since that frame (its zero is arbitrary: the world's heading)."""

_TR_INIT_VAR = 1e-8
"""Prior variance (m^2) of the free root's translation at the first frame: zero by the definition of
the centre (where the root starts), made positive so that P stays invertible."""


_CHI2_TABLES: dict = {}


def _chi2_table(p: float, top: int) -> np.ndarray:
    """``[nan, chi2.isf(p, 1), ..., chi2.isf(p, top)]`` (the upper ``p`` quantile for every number of
    degrees of freedom up to ``top``), computed once per process for each ``(p, top)``: the compiled
    steady loop's tables (a method is built per run, and scipy takes milliseconds for them)."""
    key = (float(p), int(top))
    hit = _CHI2_TABLES.get(key)
    if hit is None:
        from scipy.stats import chi2
        hit = _CHI2_TABLES[key] = np.r_[np.nan, chi2.isf(float(p), np.arange(1, int(top) + 1, dtype=float))]
    return hit


def _translation_prior(sd_m: float, return_tau_s: float, accel_tau_s: float, tau_s: float):
    """The free root's model, per world axis, over ``[a, v_c, p_c, m, v, p]`` (m/s^2, m/s, m, m/s^2,
    m/s, m; world frame).

    The prior of the root acceleration ``a``: with ``dv_c = a`` and ``dp_c = v_c`` (exact kinematics
    of a displacement ``p_c`` from a centre), ``da = -(c2 a + c1 v_c + c0 p_c) + w``, w white, with the
    characteristic polynomial ``(s + 1/accel_tau_s)(s + 1/return_tau_s)^2``, its PSD chosen so that
    ``p_c`` has the stationary sd ``sd_m``: the body stays near a centre, so its acceleration has no
    power at zero frequency, where a tilt of the whole body looks the same to every unit.
    The reported translation ``p``: ``a`` through the leaky integration ``dm = (a - m)/tau_s``,
    ``dv = (a - m) - v/tau_s``, ``dp = v - p/tau_s`` (a kinematic operator on ``a`` that feeds nothing
    back: ``p`` is the true translation through ``(tau_s s / (tau_s s + 1))^3`` where ``a`` is right;
    ``p_c`` is not reported, as the prior's pull distorts it at the motion's frequencies).
    Returns ``(A (6, 6), q the PSD of w ((m/s^3)^2/s), the stationary variance of v_c (m^2/s^2))``."""
    from scipy.linalg import solve_continuous_lyapunov
    al, be, r = 1.0 / accel_tau_s, 1.0 / return_tau_s, 1.0 / tau_s
    A = np.zeros((6, 6))
    A[0, :3] = [-(al + 2 * be), -(2 * al * be + be * be), -al * be * be]
    A[1, 0] = A[2, 1] = 1.0
    A[3, 0], A[3, 3] = r, -r
    A[4, 0], A[4, 3], A[4, 4] = 1.0, -1.0, -r
    A[5, 4], A[5, 5] = 1.0, -r
    B = np.zeros((3, 3))
    B[0, 0] = 1.0
    S = solve_continuous_lyapunov(A[:3, :3], -B)       # the stationary covariance for a unit PSD
    q = sd_m * sd_m / S[2, 2]
    return A, q, q * S[1, 1]


class ModelBasedMethod:
    """Joint angles, rates and accelerations of the whole chain from all units at once.

    Parameters
    ----------
    model : the body model (units as mounted, after calibration).
    noise_cov_g2 : ``{unit name: (3, 3)}`` measurement noise covariance in g^2 (unit frame);
        units not named get the default ``(5 mg)^2 I``.  ``None``: the default for all.
    jerk_psd : white-jerk power spectral density per DOF, rad^2/s^5 (float or (D,)).
    moving_root : estimate the root's linear acceleration (world frame) as a random walk.
    root_accel_psd : its PSD, (m/s^2)^2/s.
    init_sd_deg, init_rate_sd_degps, init_accel_sd_degps2 : prior sd of the first frame's angles
        (around the gravity method's solution), rates and accelerations (around zero).
    init_root_sd_mps2 : prior sd of the root acceleration (around zero).
    singular_sd_deg : a DOF whose sd exceeds this is flagged ``FLAG_SINGULAR``.
    unobservable_sd_cap_deg : cap on the sd of angles gravity cannot observe.
    startup_frames, startup_rate_degps : length of the start-up bank and its rate hypotheses.
    nis_gate, nis_memory, max_inflate : innovation-consistency inflation (``nis_gate=0``: off).
    estimate_bias, init_bias_sd_mg, bias_psd_g2ps : per-unit accelerometer bias states.
    recover_frames, recover_p : restart after this many consecutive frames whose innovation
        exceeds its chi-square level at ``recover_p``, at a frame the chain is at rest
        (``recover_frames=0``: off).
    gap_frames : a time step longer than this many sample periods is a gap; the filter restarts
        there if the prediction knows less than the start-up prior (0: off).
    static_startup : output the closed-form solution during a start-up bank where the frame is
        consistent with rest and with the bank.
    honest_sd : scale the reported sd by the square root of the normalised innovation squared
        (running mean, or the frame's own value if larger) where it exceeds 1.
    estimate_translation, translation_tau_s, translation_sd_m, root_return_tau_s, root_accel_tau_s :
        a free root's translation (output ``translation_m``, ``translation_sd_m``, metres, world
        frame): see :func:`_translation_prior`.
    """

    name = "model"
    uses_gyro = True              # the pipeline passes a recording's gyroscope readings to step / smooth
    Params = ModelParams          # the options, as a frozen dataclass (the capture registry checks names against it)
    _steady_loop = True           # steady frames through the compiled loop where numba is on (False: the Python loop)

    def __init__(self, model: BodyModel, params: ModelParams | None = None, *, monitor=None, **options):
        if params is None:
            params = ModelParams.from_options(options)
        elif options:
            ModelParams.from_options(options)                 # names checked
            params = replace(params, **options)
        self.params = params
        p = params
        if not model.units:
            raise EstimatorError(f"model '{model.name}' has no units; the model-based estimator needs at least one")
        self.model = model
        d = model.ndof
        self.ndof = d
        # a free root (the model's only root joint) translates: its translation's second derivative is
        # the root acceleration, so the filter estimates that and integrates it (leaky) to a translation
        roots = [j for j in model.joints if j.parent == WORLD]
        self.reports_translation = bool(p.estimate_translation) and len(roots) == 1 and roots[0].free
        # the centred prior's states (below): a free root's, or a moving root's with root_prior="centred"
        self.translating = self.reports_translation or (bool(p.moving_root) and p.root_prior == "centred")
        self.moving_root = bool(p.moving_root) or self.translating
        self.estimate_bias = bool(p.estimate_bias)
        self._b0 = 3 * d + (3 if self.moving_root else 0)          # first bias state
        self._b1 = self._b0 + (3 * len(model.units) if self.estimate_bias else 0)
        # the free root's states after the biases, 3 each (x, y, z, world frame): v_c, p_c, m, v, p
        self._t0 = self._b1
        self.n = self._t0 + (15 if self.translating else 0)
        self._tr_p = slice(self._t0 + 12, self._t0 + 15)           # the translation (m, world frame)
        if self.translating:
            self._tr_A, self._tr_q, self._tr_var_v = _translation_prior(
                float(p.translation_sd_m), float(p.root_return_tau_s), float(p.root_accel_tau_s),
                float(p.translation_tau_s))
        self.bias_psd = float(p.bias_psd_g2ps)
        self._init_bias_var = (float(p.init_bias_sd_mg) / 1000.0) ** 2
        jerk = np.broadcast_to(np.asarray(p.jerk_psd, float), (d,)).copy()
        self.jerk_psd = jerk
        self.root_accel_psd = float(p.root_accel_psd)
        noise_cov_g2, warn_unobservable = p.noise_cov_g2, p.warn_unobservable
        unobservable_sd_cap_deg, singular_sd_deg = p.unobservable_sd_cap_deg, p.singular_sd_deg
        self.R_unit = self._noise(noise_cov_g2)
        self.h = SpecificForceModel(model)
        self.unobservable = unobservable_dofs(model)
        if warn_unobservable and self.unobservable:
            warn("accelerometers cannot observe the angle of " + "; ".join(
                f"{k} ({v})" for k, v in self.unobservable.items()) + ": the model-based estimator reports it "
                "as NaN with a growing sd (its rate is still estimated)", ObservabilityWarning)
        self._unobs = np.array([model.dof_names.index(k) for k in self.unobservable], dtype=int)
        self._cap_var = np.radians(unobservable_sd_cap_deg) ** 2
        self._sing_sd = np.radians(singular_sd_deg)
        self._limits = model.limits_rad()
        self._init_sd = np.array([np.radians(p.init_sd_deg), np.radians(p.init_rate_sd_degps),
                                  np.radians(p.init_accel_sd_degps2), p.init_root_sd_mps2], float)
        self._joint_dofs = [np.arange(j.dof_offset, j.dof_offset + j.ndof) for j in model.joints]
        seg_units = {s: [u.index for u in model.units_on(s)] for s in model.segments}
        self._joint_units = [seg_units[j.segment] for j in model.joints]
        self._nis_gate = float(p.nis_gate)
        self._nis_memory = float(p.nis_memory)
        self._max_inflate = float(p.max_inflate)
        self.policy = RestartPolicy(p.startup_frames, np.radians(float(p.startup_rate_degps)), p.recover_frames,
                                    p.recover_p, p.gap_frames, p.startup_prune_nats)
        self._FQ_cache: dict = {}
        self._rows_cache: dict = {}
        self._steady_consts = None          # the compiled steady loop's constants (built at first use)
        self._static_startup = bool(p.static_startup)
        self._honest_sd = bool(p.honest_sd)
        self._adapt = bool(p.adapt_noise)
        self._noise_memory_s = float(p.noise_memory_s)
        # the largest noise scale: the adapted noise never exceeds noise_max_mg per axis (a filter
        # that lost lock must not explain its innovations away as noise)
        tr0 = np.trace(self.R_unit, axis1=1, axis2=2) / 3.0
        self._alpha_max = np.maximum((float(p.noise_max_mg) / 1000.0) ** 2 / tr0, 1.0)
        self._robust_gate = chi2_isf(3, p.robust_p) if p.robust_p > 0 else 0.0
        self._robust_p = float(p.robust_p)
        self._lock_frames = int(p.lockloss_frames)
        self._lock_p = float(p.lockloss_p)
        self._adapt_q = bool(p.adapt_process)
        self._q_memory_s = float(p.process_memory_s)
        self._q_min, self._q_max = float(p.process_scale_min), float(p.process_scale_max)
        self._raw_weight = 10.0     # the sd scaling sees a downweighted unit's NIS, at most 10x the robust one
        var0 = np.concatenate([np.full(d, self._init_sd[0] ** 2), np.full(d, self._init_sd[1] ** 2),
                               np.full(d, self._init_sd[2] ** 2), np.full(self.n - 3 * d, 1.0)])
        self._P0_inv = np.diag(1.0 / var0)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self._grav = GravityMethod(model, warn_unobservable=False,
                                           noise_cov_g2={u: self.R_unit[i] for i, u in enumerate(model.unit_names)})
        except (ValueError, AccmocapError):
            self._grav = None           # a segment without units: no closed-form solution
        # the closed-form monitor (a capture method object: init_state/step), or None
        self.monitor = monitor if p.monitor_sigma > 0 else None
        self._R_inv_unit = np.linalg.inv(self.R_unit)
        self._persist = max(int(p.recover_frames), 1)     # frames of disagreement before the value changes
        self._mon_sigma = float(p.monitor_sigma)
        # gyroscopes: a variant of this method (same options, a longer state) per set of gyroscope
        # units, built at the first chunk that carries gyroscope readings (:meth:`_gyro_variant`)
        self._gyro = False
        self._gidx = np.zeros(0, dtype=int)
        self._g0 = self._g1 = self._t0
        self._use_gyro = bool(p.use_gyro)
        self._gyro_var = np.radians(float(p.gyro_noise_dps)) ** 2                 # (rad/s)^2 per axis
        self._gyro_rel = float(p.gyro_rate_error_pct) / 100.0                     # sd per axis / |omega|
        self._gyro_bias_psd = np.radians(1.0) ** 2 * float(p.gyro_bias_psd_dps2ps)   # (rad/s)^2/s
        self._init_gyro_bias_var = np.radians(float(p.init_gyro_bias_sd_dps)) ** 2
        self._est_gyro_bias = True if p.estimate_gyro_bias is None else bool(p.estimate_gyro_bias)
        self._variants: dict = {}
        self._drift = np.radians(float(p.gyro_heading_drift_dps))                 # rad/s

    def _gyro_variant(self, gidx: tuple) -> "ModelBasedMethod":
        """This method with gyroscopes on the units ``gidx`` (model order): the state gains a bias
        per gyroscope axis (``estimate_gyro_bias``; rad/s, unit frame) after the accelerometer
        biases, before a free root's translation states; the update stacks the gyroscope readings
        after the accelerometers'.  Cached: the same options always give the same variant."""
        hit = self._variants.get(gidx)
        if hit is not None:
            return hit
        v = copy.copy(self)
        v._variants = {}
        v._FQ_cache = {}
        v._rows_cache = {}
        v._steady_consts = None
        v._gyro = True
        v._gidx = np.array(gidx, dtype=int)
        ng = 3 * len(gidx) if self._est_gyro_bias else 0
        v._g0 = self._t0
        v._g1 = v._t0 = self._t0 + ng
        v.n = self.n + ng
        v._tr_p = slice(v._t0 + 12, v._t0 + 15)
        var0 = 1.0 / np.diagonal(self._P0_inv)
        var0 = np.concatenate([var0[:v._g0], np.full(ng, self._init_gyro_bias_var), var0[v._g0:]])
        v._P0_inv = np.diag(1.0 / var0)
        self._variants[gidx] = v
        return v

    # ------------------------------------------------------------------ set-up
    def _noise(self, noise_cov_g2) -> np.ndarray:
        names = self.model.unit_names
        R = np.tile(np.eye(3) * 0.005 ** 2, (len(names), 1, 1))
        if noise_cov_g2 is None:
            return R
        if not isinstance(noise_cov_g2, dict):
            raise EstimatorError("noise_cov_g2 must be a dict {unit name: (3, 3) covariance in g^2} or None, "
                                 f"got {type(noise_cov_g2).__name__}")
        for name, cov in noise_cov_g2.items():
            if name not in names:
                raise EstimatorError(f"noise_cov_g2 names unit '{name}', which model '{self.model.name}' does not "
                                     f"have (units: {', '.join(names)})")
            c = np.asarray(cov, float)
            if c.shape != (3, 3) or not np.all(np.isfinite(c)) or not np.allclose(c, c.T, atol=1e-15):
                raise EstimatorError(f"noise_cov_g2['{name}'] must be a symmetric (3, 3) matrix in g^2, "
                                     f"got shape {c.shape}")
            if np.linalg.eigvalsh(c).min() <= 0:
                raise EstimatorError(f"noise_cov_g2['{name}'] must be positive definite (g^2); e.g. "
                                     "(0.005**2) * numpy.eye(3) for 5 mg white noise")
            R[names.index(name)] = c
        return R

    def _FQ(self, dt: float):
        key = round(dt, 12)
        hit = self._FQ_cache.get(key)
        if hit is not None:
            return hit
        d, n = self.ndof, self.n
        F = np.eye(n)
        I = np.eye(d)
        F[:d, d:2 * d] = dt * I
        F[:d, 2 * d:3 * d] = 0.5 * dt * dt * I
        F[d:2 * d, 2 * d:3 * d] = dt * I
        Q = np.zeros((n, n))
        blk = np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6], [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                        [dt ** 3 / 6, dt ** 2 / 2, dt]])
        for a in range(3):
            for b in range(3):
                Q[a * d:(a + 1) * d, b * d:(b + 1) * d] = np.diag(self.jerk_psd * blk[a, b])
        if self.moving_root:
            Q[3 * d:3 * d + 3, 3 * d:3 * d + 3] = np.eye(3) * self.root_accel_psd * dt
        if self.estimate_bias:
            b, b1 = self._b0, self._b1
            Q[b:b1, b:b1] = np.eye(b1 - b) * self.bias_psd * dt
        if self._g1 > self._g0:
            Q[self._g0:self._g1, self._g0:self._g1] = np.eye(self._g1 - self._g0) * self._gyro_bias_psd * dt
        if self.translating:
            Fa, Qa = self._translation_FQ(dt)
            for k in range(3):                      # x, y, z: independent, the same dynamics
                ix = [3 * d + k] + [self._t0 + 3 * j + k for j in range(5)]
                F[np.ix_(ix, ix)] = Fa
                Q[np.ix_(ix, ix)] = Qa
        if len(self._FQ_cache) > 64:
            self._FQ_cache.clear()
        self._FQ_cache[key] = (F, Q)
        return F, Q

    def _translation_FQ(self, dt: float):
        """Exact discretisation over ``dt`` (s) of one axis of ``[a, v, p]`` (root acceleration m/s^2,
        velocity m/s, translation m, world frame) under the prior of :func:`_translation_prior`
        (Van Loan's matrix exponential).  Returns ``(F (3, 3), Q (3, 3))``."""
        from scipy.linalg import expm
        A = self._tr_A
        Wc = np.zeros((6, 6))
        Wc[0, 0] = self._tr_q
        M = np.zeros((12, 12))
        M[:6, :6], M[:6, 6:], M[6:, 6:] = -A * dt, Wc * dt, A.T * dt
        E = expm(M)
        F = E[6:, 6:].T
        Q = F @ E[:6, 6:]
        return F, 0.5 * (Q + Q.T)

    def _condition_translation(self, x, P, up):
        """The full state after a cubature update ``up`` of the observed part ``x[:, :t0]`` (every state
        but the free root's v_c, p_c, m, v, p, which no reading depends on).  Those follow by Gaussian
        conditioning on the observed part, exactly (their regression on it, ``G = P21 P11^-1``):
        ``x2 += G (x1_post - x1)``, ``P21 = G P11_post``, ``P22 -= G (P11 - P11_post) G^T``.  The
        cubature points are then not spread over dimensions the readings do not see (which changes
        the rule, its points lying at sqrt(n) sd: spread over 9 more, the filter lost the pelvis)."""
        t0 = self._t0
        P11, P21, P22 = P[:, :t0, :t0], P[:, t0:, :t0], P[:, t0:, t0:]
        G = np.swapaxes(np.linalg.solve(P11, np.swapaxes(P21, 1, 2)), 1, 2)          # (H, 9, t0)
        Pn = np.empty_like(P)
        Pn[:, :t0, :t0] = up.P
        Pn[:, t0:, :t0] = G @ up.P
        Pn[:, :t0, t0:] = np.swapaxes(Pn[:, t0:, :t0], 1, 2)
        # P22 - G (P11 - P11_post) G^T, as the Schur complement P22 - G P12 (the prior's variance the
        # observed part does not explain, >= 0) plus G P11_post G^T (>= 0): the one subtraction is then
        # of the prior alone, so rounding cannot turn a tiny posterior variance negative
        schur = P22 - G @ np.swapaxes(P21, 1, 2)
        schur = 0.5 * (schur + np.swapaxes(schur, 1, 2))
        d = np.einsum("hii->hi", schur)
        np.einsum("hii->hi", schur)[...] = np.maximum(d, 0.0)
        P22n = schur + G @ up.P @ np.swapaxes(G, 1, 2)
        Pn[:, t0:, t0:] = 0.5 * (P22n + np.swapaxes(P22n, 1, 2))
        xn = np.concatenate([up.x, x[:, t0:] + np.einsum("hij,hj->hi", G, up.x - x[:, :t0])], axis=1)
        return xn, Pn

    def _rows(self, valid_row: np.ndarray, chol: bool = False):
        """Measurement selector and noise for one frame's valid units (cached by pattern); with
        ``chol``, also ``Lr^T`` where ``Lr Lr^T = R`` (for the covariance update)."""
        key = valid_row.tobytes()
        hit = self._rows_cache.get(key)
        if hit is None:
            idx = np.nonzero(valid_row)[0]
            R = np.zeros((3 * len(idx), 3 * len(idx)))
            for i, k in enumerate(idx):
                R[3 * i:3 * i + 3, 3 * i:3 * i + 3] = self.R_unit[k]
            hit = (idx, R, np.linalg.cholesky(R).T)
            self._rows_cache[key] = hit
        return hit if chol else hit[:2]

    def _closed_form(self, f: np.ndarray, vrow: np.ndarray, prev_q: np.ndarray | None):
        """The gravity method's solution of one frame (angles and sd, (D,) each, NaN where it cannot
        observe), the branch nearest ``prev_q``; None where it has no solution (no units on a segment)."""
        if self._grav is None:
            return None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out, _ = self._grav.step({"prev_q": None if prev_q is None else np.asarray(prev_q, float)},
                                         np.zeros(1), f[None], vrow[None])
        except (ValueError, AccmocapError):
            return None
        return out.q_rad[0], out.sd_rad[0]

    def _initial(self, f0: np.ndarray, valid0: np.ndarray, prev_q: np.ndarray | None = None):
        """Prior mean and covariance at the first frame (or a restart), from the gravity method's
        solution (the branch nearest ``prev_q``, if given)."""
        d = self.ndof
        x = np.zeros(self.n)
        cf = self._closed_form(f0, valid0, prev_q) if valid0.any() else None
        if cf is not None:
            q0 = np.nan_to_num(cf[0])
            if prev_q is not None and len(self._unobs):
                q0[self._unobs] = prev_q[self._unobs]
            sd_q = self._init_sd[0]
        elif prev_q is not None or not valid0.any():
            q0 = np.zeros(d) if prev_q is None else np.array(prev_q, float)
            sd_q = self._init_sd[0]
        else:
            # a segment without units: the gravity method cannot start; search a grid of poses
            q0, sd_q = self._grid_pose(f0, valid0)
        x[:d] = q0
        var = np.concatenate([np.full(d, sd_q ** 2), np.full(d, self._init_sd[1] ** 2),
                              np.full(d, self._init_sd[2] ** 2)])
        if self.moving_root:
            var = np.concatenate([var, np.full(3, self._init_sd[3] ** 2)])
        if self.estimate_bias:
            var = np.concatenate([var, np.full(self._b1 - self._b0, self._init_bias_var)])
        if self._g1 > self._g0:
            var = np.concatenate([var, np.full(self._g1 - self._g0, self._init_gyro_bias_var)])
        if self.translating:
            # the centre is the first frame's position: p starts at zero (a tiny variance, so that P
            # stays invertible), v at zero with the prior's stationary variance; a restart carries
            # both over (step)
            var = np.concatenate([var, np.full(3, self._tr_var_v), np.full(12, _TR_INIT_VAR)])
        P = np.diag(var)
        if len(self._unobs):
            # without gyroscopes the angle is unknown; with them, it is the rotation since the start
            # (the world's heading is arbitrary), known there, and its sd grows with the bias drift
            P[self._unobs, self._unobs] = self._cap_var if not self._gyro else _UNOBS_INIT_VAR
        return x, P

    def _grid_pose(self, f0, valid0, max_poses: int = 4096):
        """The best static pose on a grid within the joint limits (one sensor-model call), and a
        prior sd of half the grid spacing, for models the gravity method cannot start on."""
        d = self.ndof
        m = max(3, int(np.floor(max_poses ** (1.0 / d))))
        lim = self._limits
        lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -np.pi)
        hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], np.pi)
        axes = [np.linspace(a, b, m, endpoint=not (np.isinf(lim[k]).any())) for k, (a, b) in enumerate(zip(lo, hi))]
        Q = np.array(np.meshgrid(*axes, indexing="ij")).reshape(d, -1).T
        X = np.zeros((len(Q), self.n))
        X[:, :d] = Q
        Z = self._predict_readings(X)[:, valid0]
        cost = ((Z - f0[valid0][None]) ** 2).sum(axis=(1, 2))
        spacing = max(float(np.max((hi - lo) / m)), 1e-3)
        return Q[int(np.argmin(cost))], max(self._init_sd[0], 0.5 * spacing)

    def _rows_gyro(self, valid_row: np.ndarray, gyro_row: np.ndarray):
        """Like :meth:`_rows` with the valid gyroscopes ``gyro_row`` (a bool per gyroscope unit, in
        ``_gidx`` order) stacked after the accelerometers: ``(idx, gsel, R, Lr^T)``, R block diagonal
        (g^2 for the accelerometers, (rad/s)^2 for the gyroscopes)."""
        key = valid_row.tobytes() + b"|" + gyro_row.tobytes()
        hit = self._rows_cache.get(key)
        if hit is None:
            idx, Ra = self._rows(valid_row)
            gsel = np.nonzero(gyro_row)[0]
            m = len(Ra)
            R = np.zeros((m + 3 * len(gsel), m + 3 * len(gsel)))
            R[:m, :m] = Ra
            R[m:, m:] = np.eye(3 * len(gsel)) * self._gyro_var
            hit = (idx, gsel, R, np.linalg.cholesky(R).T)
            self._rows_cache[key] = hit
        return hit

    def _h_rows_gyro(self, idx, gsel):
        """State points (N, n) -> the readings of accelerometers ``idx`` (g) then gyroscopes ``gsel``
        (rad/s, positions in ``_gidx``), (N, 3 len(idx) + 3 len(gsel))."""
        d = self.ndof
        gu = self._gidx[gsel]

        def h(X):
            root = X[:, 3 * d:3 * d + 3] if self.moving_root else None
            Z, Wg = self.h.with_gyro(X[:, :d], X[:, d:2 * d], X[:, 2 * d:3 * d], root)
            if self.estimate_bias:
                Z = Z + X[:, self._b0:self._b1].reshape(len(X), -1, 3)
            Wg = Wg[:, gu]
            if self._g1 > self._g0:
                Wg = Wg + X[:, self._g0:self._g1].reshape(len(X), -1, 3)[:, gsel]
            return np.concatenate([Z[:, idx].reshape(len(X), -1), Wg.reshape(len(X), -1)], axis=1)
        return h

    def _h_rows(self, idx):
        """The measurement function of the units ``idx``: state points (N, n) -> readings (N, 3 len(idx)), g."""
        if len(idx) == len(self.model.units):          # every unit, in order: no copy
            return lambda X: self._predict_readings(X).reshape(len(X), -1)
        return lambda X: self._predict_readings(X)[:, idx].reshape(len(X), -1)

    def _predict_readings(self, X: np.ndarray) -> np.ndarray:
        """Readings (N, K, 3) in g for state points X (N, n): sensor model plus estimated bias."""
        d = self.ndof
        root = X[:, 3 * d:3 * d + 3] if self.moving_root else None
        Z = self.h(X[:, :d], X[:, d:2 * d], X[:, 2 * d:3 * d], root)
        if self.estimate_bias:
            Z = Z + X[:, self._b0:self._b1].reshape(len(X), -1, 3)
        return Z

    def _first_update(self, X0, P0, f, vrow, iterations: int = 12):
        """First-frame update of every hypothesis of the bank at once: the maximum a posteriori
        state of this frame under each prior ``(X0[h], P0[h])`` (Gauss-Newton, i.e. the iterated
        extended Kalman filter, with a central-difference Jacobian; one vectorised sensor-model
        call per iteration for all the hypotheses, halving steps that would raise the cost).
        Returns ``(X, P, loglik)``, ``loglik`` (H,) the frame's Laplace log-likelihood
        ``-J/2 - log det(S)/2`` (J the MAP cost), the bank's first term.

        Not a sigma-point update: the prior is broad (20 deg, 60 deg/s), and a cubature rule spread
        over it fits the *expected* reading over the prior, which differs from the reading at the
        state by the prior's centripetal term (quadratic in the rates) and the curvature of the
        gravity terms.  That offset does not shrink with the measurement noise, so the smaller the
        assumed noise, the more sd the first frame was off (1.4 deg, 11 sd, on an exact rest
        recording at 1 mg), and the bank started from there.  The MAP is exact where the data
        are (zero residual and zero prior deviation at the true state at rest).

        One frame cannot tell the sign of a rate (centripetal terms are quadratic in it; at zero
        rate the Jacobian has no rate column), so the rates keep the MAP value but their prior
        variance, uncorrelated with the rest: the next frames decide them.  The covariance is the
        Joseph form, a sum of two positive semi-definite terms, which rounding cannot make
        indefinite however small R is (``P0 - K S K^T`` cancels to ~ eps cond(S) and did)."""
        d, n = self.ndof, self.n
        Hn = len(X0)
        idx, R = self._rows(vrow)
        z = f[idx].reshape(-1)
        m = len(z)
        R_inv = np.linalg.inv(R)
        P0_inv = np.linalg.inv(P0)
        step = 1e-6                          # rad, rad/s, rad/s^2, m/s^2, g: all well scaled
        offsets = np.concatenate([np.eye(n) * step, -np.eye(n) * step])                    # (2n, n)

        # Each hypothesis is a separate problem: every quantity below is computed row by row, on
        # the rows that still need it (the readings at a trial step first, their Jacobian only
        # where the step is taken), which gives every row the numbers it had when all the rows
        # were computed at every step (the sensor model is evaluated point by point).
        h_rows = self._h_rows(idx)

        def readings(X):
            """Readings at X (h, m)."""
            return h_rows(X)

        def jacobian(X):
            """Central-difference Jacobian (h, m, n) at X (h, n), from one call."""
            pts = (X[:, None, :] + offsets[None]).reshape(-1, n)
            Z = h_rows(pts).reshape(len(X), 2 * n, m)
            return np.swapaxes(Z[:, :n] - Z[:, n:2 * n], 1, 2) / (2 * step)

        def cost(X, h, rows):
            e, dx = z[None] - h, X - X0[rows]
            return np.einsum("hm,mk,hk->h", e, R_inv, e) + np.einsum("hn,hnk,hk->h", dx, P0_inv[rows], dx)

        # a diagonal prior (the usual start; not a restart that carries a block over): J P0 as a
        # column scaling, which is the product J @ P0 term by term (its other terms are exact zeros)
        p0_diag = np.einsum("hii->hi", P0)
        diag = np.count_nonzero(P0) == np.count_nonzero(p0_diag)

        def gain(Jac, rows):
            JP = Jac * p0_diag[rows][:, None, :] if diag else Jac @ P0[rows]
            S = JP @ np.swapaxes(Jac, 1, 2) + R
            return S, np.swapaxes(np.linalg.solve(S, JP), 1, 2)                  # K (h, n, m)

        x = np.array(X0, float)
        h = readings(x)
        Jac = jacobian(x)
        J = cost(x, h, slice(None))
        active = np.ones(Hn, bool)
        for _ in range(iterations):
            act = np.nonzero(active)[0]
            _, K = gain(Jac[act], act)
            xa = x[act]
            dxa = X0[act] + np.einsum("hnm,hm->hn", K, z[None] - h[act]
                                      - np.einsum("hmn,hn->hm", Jac[act], X0[act] - xa)) - xa
            dx = np.zeros_like(x)
            dx[act] = dxa
            pending = active.copy()
            moved = np.zeros(Hn, bool)
            for _half in range(20):          # the Gauss-Newton step, halved where the cost would rise
                pr = np.nonzero(pending)[0]
                xt = x[pr] + dx[pr]
                ht = readings(xt)
                Jt_cost = cost(xt, ht, pr)
                okr = Jt_cost <= J[pr]
                ok = pr[okr]
                conv = ok[np.abs(xt[okr] - x[ok]).max(axis=1) < 1e-10]
                if len(ok):
                    x[ok], h[ok], J[ok] = xt[okr], ht[okr], Jt_cost[okr]
                    Jac[ok] = jacobian(x[ok])
                moved[ok] = True
                active[conv] = False
                pending[ok] = False
                if not pending.any():
                    break
                dx[pending] *= 0.5
            active &= moved                  # no step lowers the cost: that one is at its minimum
            if not active.any():
                break
        S, K = gain(Jac, slice(None))
        A = np.eye(n)[None] - K @ Jac
        AP = A * p0_diag[:, None, :] if diag else A @ P0
        P = AP @ np.swapaxes(A, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)               # Joseph form
        ll = -0.5 * J - np.log(np.diagonal(np.linalg.cholesky(S), axis1=1, axis2=2)).sum(axis=1)
        r = slice(d, 2 * d)
        P[:, r, :] = 0.0
        P[:, :, r] = 0.0
        P[:, r, r] = P0[:, r, r]
        return x, 0.5 * (P + np.swapaxes(P, 1, 2)), ll

    def _hypotheses(self, x0, P0):
        """Start-up bank: the first frame's prior replicated with different joint rates.

        A single frame tells little about rates (centripetal terms are quadratic in them), and a
        filter started with the wrong rate can lock onto a wrong but self-consistent trajectory.
        So the first ``startup_frames`` run a bank of filters whose prior rates are 0 and
        +-``startup_rate`` per DOF (all combinations up to 81, else one DOF at a time); after the
        start-up the bank collapses to the hypothesis with the largest likelihood.
        """
        d = self.ndof
        r = self.policy.startup_rate
        if not self.policy.uses_bank():
            return x0[None], P0[None]
        grid = self.policy.rate_grid(d)
        X = np.repeat(x0[None], len(grid), axis=0)
        X[:, d:2 * d] = grid
        P = np.repeat(P0[None], len(grid), axis=0)
        P[:, d:2 * d, d:2 * d] = np.eye(d) * (0.5 * r) ** 2
        return X, P

    # ------------------------------------------------------------------ the method interface
    def init_state(self) -> dict:
        """``x`` (H, n) and ``P`` (H, n, n): H = 1 after the start-up bank has collapsed;
        ``loglik`` (H,); ``t`` the last frame's time; ``k`` frames seen; ``nis`` the running mean of
        the normalised innovation squared; ``k0`` the frame count at the last (re)start; ``dt`` the
        last regular frame interval (s); ``bad`` consecutive frames with inconsistent innovations;
        ``q_good`` the angles at the last consistent frame; ``restart`` whether the next frame
        restarts; ``restarts`` restarts so far."""
        return {"x": None, "P": None, "loglik": None, "t": None, "k": 0, "nis": 1.0, "k0": 0, "dt": None,
                "bad": 0, "q_good": None, "restart": False, "restarts": 0,
                "alpha": np.ones(len(self.model.units)), "n_alpha": 0,
                "win": np.zeros((max(self._lock_frames, 1), 2)), "win_i": 0, "lost": False, "lost_mon": False, "reset_left": 0,
                "dis": 0, "mon": None if self.monitor is None else self.monitor.init_state(),
                "beta": np.ones(self.ndof), "rho": np.ones(self.ndof)}

    def _adapt_process(self, beta, rho, x_prior, x_post, P_prior, P_post, dt, n_frames):
        """Process noise that follows the motion: a scale ``beta_j`` on each DOF's white-jerk PSD.

        The update moves a DOF's acceleration by ``delta = (K v)_j``, whose variance the filter
        expects to be ``(P_prior - P_post)_jj``.  Corrections smaller than that (slow, smooth motion)
        say the assumed jerk is too large: the filter follows noise and its sd is too wide; larger
        ones say it is too small.  ``rho_j`` is the exponentially weighted mean of the ratio over
        ``process_memory_s`` (each frame's ratio clipped at 25), and ``beta_j`` moves by the factor
        ``rho_j`` per ``process_memory_s`` (``beta *= rho ** (1 - lambda)`` per frame), within
        ``[process_scale_min, process_scale_max]``; it settles where the corrections are as large as
        expected."""
        d = self.ndof
        sl = slice(2 * d, 3 * d)
        delta = x_post[sl] - x_prior[sl]
        expect = np.diagonal(P_prior)[sl] - np.diagonal(P_post)[sl]
        r = np.minimum(delta * delta / np.maximum(expect, 1e-300), 25.0)
        r[self._unobs] = 1.0
        lam = math.exp(-(dt if dt else 0.01) / self._q_memory_s)
        lam_r = min(lam, n_frames / (n_frames + 1.0))
        rho = lam_r * rho + (1.0 - lam_r) * r
        beta = np.clip(beta * rho ** (1.0 - lam), self._q_min, self._q_max)
        return beta, rho

    def _static_residuals(self, q_cf, f_g, valid):
        """(N, K) each unit's squared Mahalanobis distance (nominal noise) between its reading and the
        reading of the chain at rest in the closed-form pose (one vectorised sensor-model call for the
        chunk); 0 for invalid units.  Small where the closed form is exact (the chain at rest), large
        where motion makes it wrong."""
        N = len(q_cf)
        X = np.zeros((N, self.n))
        X[:, :self.ndof] = np.nan_to_num(q_cf)
        Z = self.h(X[:, :self.ndof], X[:, self.ndof:2 * self.ndof], X[:, 2 * self.ndof:3 * self.ndof], None)
        with np.errstate(invalid="ignore", over="ignore"):
            r = np.where(valid[..., None], f_g - Z, 0.0)
            r = np.nan_to_num(r, nan=0.0, posinf=0.0, neginf=0.0)
        return np.einsum("nki,kij,nkj->nk", r, self._R_inv_unit, r)

    def _compare(self, i, mon, q_out, sd_out, flags, dis, alpha, vrow, consistent):
        """The frame's filter output against the closed-form monitor: where an angle the monitor can
        trust (finite, not flagged motion, singular or no data) differs from the filter's by more than
        ``monitor_sigma`` joint sd (``sqrt(sd_f^2 + sd_cf^2)``, the closed form's sd widened by the
        square root of how far the frame is from the chain at rest, per measurement), the joint gets
        ``FLAG_DISAGREE`` and an sd of ``sqrt((diff/2)^2 + max sd^2)``.  Its value is decided by
        evidence: the filter's where its recent innovations are consistent (``consistent``) or the
        disagreement is younger than ``recover_frames`` frames, else the closed form's (a direct
        measurement; the midpoint was tried and was worse than either).  (Preferring the closed
        form wherever the frame looks like rest, and restarting there, was tried: a 3-segment chain
        in motion was then restarted on a wrong gravity branch, 4.9 -> 97 deg.)  Returns ``(consecutive disagreeing frames, at_rest)``."""
        q_cf, sd_cf, usable, e_static = mon
        u = usable[i]
        if not u.any() or not vrow.any():
            return dis, False
        diff = (q_out[i] - q_cf[i] + np.pi) % (2 * np.pi) - np.pi
        lim2 = self._mon_sigma ** 2
        d2 = diff * diff
        if not np.any(u & (d2 > lim2 * (sd_out[i] ** 2 + sd_cf[i] ** 2))):
            return 0, False                          # agree even before the closed form's sd is widened
        # the closed form's sd, widened by how far the frame is from the chain at rest (its model)
        es = float((e_static[i][vrow] / np.maximum(alpha[vrow], 1.0)).sum())
        m = 3 * int(vrow.sum())
        at_rest = es <= chi2_isf(m, 1e-3)
        sd_c = sd_cf[i] * np.sqrt(max(1.0, es / m))
        off = u & (d2 > lim2 * (sd_out[i] ** 2 + sd_c ** 2))
        if not off.any():
            return 0, at_rest
        half = 0.5 * diff[off]
        if consistent or dis + 1 < self._persist:
            pass                                     # the filter explains the data (or one frame says little)
        else:
            q_out[i, off] = q_cf[i, off]             # it does not: the closed form, a direct measurement
        sd_out[i, off] = np.sqrt(half ** 2 + np.maximum(sd_out[i, off], sd_c[off]) ** 2)
        for ji, dofs in enumerate(self._joint_dofs):
            if off[dofs].any():
                flags[i, ji] |= FLAG_DISAGREE
        return dis + 1, at_rest

    def _mismatch_var(self, P_prior, Pxz, R0, excess):
        """Angle variance (D,) that the units' excess noise (``excess_k R0_k``, the part of the adapted
        noise above the nominal) causes if it does not average out over time (a fixed geometry or
        mounting error, soft tissue): the variance of a one-frame estimate of the state from that
        noise alone, ``(H^T R_ex^-1 H + P0^-1)^-1`` with ``H = Pxz^T P^-1`` the statistical
        linearisation of this frame's update and ``P0`` the start-up prior (which bounds what one
        frame cannot determine).  (Its angle block alone, with the rates known, was too small: 84 %
        coverage on an uncalibrated arm swing against 98 %.)  The filter's own covariance averages the noise over time, which
        is right for white noise only; the reported variance adds this term."""
        d = self.ndof
        sc = np.sqrt(np.repeat(excess, 3))
        if len(sc) < len(R0):                      # gyroscope rows: no excess accelerometer noise
            sc = np.concatenate([sc, np.ones(len(R0) - len(sc))])
        try:
            Hm = np.linalg.solve(P_prior, Pxz).T                              # (m, n)
            Rex_inv = np.linalg.inv(R0 * sc[:, None] * sc[None, :])
            P0_inv = self._P0_inv if not self.translating else self._P0_inv[:self._t0, :self._t0]
            C = np.linalg.inv(Hm.T @ Rex_inv @ Hm + P0_inv)
        except np.linalg.LinAlgError:
            return None
        return np.maximum(np.diagonal(C)[:d], 0.0)

    def _adapt_noise(self, alpha, n_alpha, idx, innov, Pzz0, S_inv, R, R0, dt):
        """Covariance matching (Sage-Husa, post-fit form) of each valid unit's noise scale.

        With the post-fit residual ``e = R S^-1 v`` (``v`` the innovation, ``S = Pzz0 + R``) and the
        updated prediction spread ``Pzz0 - Pzz0 S^-1 Pzz0``, ``E[e e^T] + Pzz0 - Pzz0 S^-1 Pzz0 = R``
        when R is right, in every direction (the pre-fit form ``v v^T - Pzz0`` is dominated by the
        directions the state explains, and stayed at zero on mismatched data).  So
        ``c_k = tr(that, unit k's block) / tr(R0_k)`` estimates the unit's noise relative to the
        nominal ``R0_k``; ``alpha_k`` is its exponentially weighted mean over ``noise_memory_s`` (a
        plain mean over the first frames), each frame's term clipped to ``[0, 16 alpha_k]`` so that
        one outlier moves it by a bounded amount.  The update uses ``max(alpha_k, 1) R0_k``: the noise
        never drops below the nominal (calibrated or estimated) one."""
        k = len(idx)
        e = R @ (S_inv @ innov)
        # block traces of e e^T + Pzz0 - Pzz0 S^-1 Pzz0 (diagonals only), the accelerometers' (the
        # first 3 k rows; gyroscope rows after them keep their nominal noise)
        diag = e * e + np.diagonal(Pzz0) - np.einsum("ij,ji->i", Pzz0, S_inv @ Pzz0)
        tr_m = diag[:3 * k].reshape(k, 3).sum(axis=1)
        tr_r0 = np.diagonal(R0)[:3 * k].reshape(k, 3).sum(axis=1)
        a = alpha[idx]
        c = np.minimum(np.maximum(tr_m / tr_r0, 0.0), 16.0 * np.maximum(a, 1.0))
        lam = min(math.exp(-(dt if dt else 0.01) / self._noise_memory_s), n_alpha / (n_alpha + 1.0))
        alpha = alpha.copy()
        alpha[idx] = np.minimum(lam * a + (1.0 - lam) * c, self._alpha_max[idx])
        return alpha, n_alpha + 1

    def _static_output(self, f, vrow, x_best, sd_best=None, alpha=None):
        """The closed-form (gravity) angles and sd of this frame if the frame is consistent with the
        chain at rest in that pose (its rest readings within the assumed noise, chi-square test at
        1e-3) and, where ``sd_best`` is given, with the filter's estimate (every observable angle
        within 1.5 sd of it; not asked on a bank's first frame, whose estimate comes from that
        frame alone); else None."""
        d = self.ndof
        cf = self._closed_form(f, vrow, x_best[:d])
        if cf is None or not vrow.any():
            return None
        q_cf, sd_cf = cf
        q = np.where(np.isfinite(q_cf), q_cf, x_best[:d])
        X = np.zeros((1, self.n))
        X[0, :d] = q
        if self.estimate_bias:
            X[0, self._b0:self._b1] = x_best[self._b0:self._b1]
        if sd_best is not None:
            ok = np.isfinite(q_cf)
            if np.any(np.abs(q_cf[ok] - x_best[:d][ok]) > 1.5 * sd_best[ok]):
                return None
        idx, R = self._rows(vrow)
        if alpha is not None:                        # the adapted noise (per unit, never below nominal)
            sq = np.repeat(np.sqrt(np.maximum(alpha[idx], 1.0)), 3)
            R = R * sq[:, None] * sq[None, :]
        r = (f[idx] - self._predict_readings(X)[0, idx]).reshape(-1)
        if float(r @ np.linalg.solve(R, r)) > chi2_isf(len(r), 1e-3):
            return None
        return q, sd_cf

    def _should_restart(self, gap, pending, P_pred, f, vrow, prev_q, alpha=None) -> bool:
        """Restart the filter at this frame?  At a time gap where the prediction knows less about an
        observable angle than the start-up prior; or after ``recover_frames`` frames of inconsistent
        innovations, at a frame the closed-form solution explains as the chain at rest (where it is
        exact; during fast motion it is not, and the filter keeps going, flagged)."""
        if gap:
            obs = np.setdiff1d(np.arange(self.ndof), self._unobs)
            var = np.diagonal(P_pred, axis1=1, axis2=2)[:, obs]
            if len(obs) and float(np.sqrt(var.max())) > self._init_sd[0]:
                return True
        if pending and vrow.any():
            x = np.zeros(self.n)
            x[:self.ndof] = prev_q
            return self._static_output(f, vrow, x, alpha=alpha) is not None
        return False

    def _for_gyro(self, state: dict, omega_radps):
        """``(the method to run, its gyroscope readings (N, G, 3) rad/s or None, gyroscope units)``.

        Gyroscopes are used where ``omega_radps`` (N, K, 3) rad/s (unit frames, NaN where a unit has
        none) is given and ``use_gyro``.  The units that have one are fixed when the filter starts
        (the state's ``gyro_units``): those with any finite reading in that first chunk.  A filter
        started without gyroscopes goes on without them."""
        om = None
        if omega_radps is not None and self._use_gyro:
            om = np.asarray(omega_radps, float)
            if om.ndim != 3 or om.shape[1:] != (len(self.model.units), 3):
                raise EstimatorError(f"omega_radps must be (N, {len(self.model.units)}, 3) rad/s (one row per frame, "
                                     f"one block per unit of model '{self.model.name}'), got shape {om.shape}")
        gu = state.get("gyro_units")
        if gu is None:
            if om is None or state.get("x") is not None:
                return self, None, None
            gu = tuple(int(k) for k in np.nonzero(np.isfinite(om).any(axis=(0, 2)))[0]) if om.size else ()
            if not gu:
                return self, None, None
        gu = tuple(int(k) for k in gu)
        return self._gyro_variant(gu), None if om is None else om[:, list(gu)], gu

    def step(self, state: dict, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray, record: list | None = None,
             diagnostics: list | None = None, *, omega_radps: np.ndarray | None = None):
        """One chunk.  ``omega_radps``: optional (N, K, 3) gyroscope readings in rad/s, each unit's
        frame, NaN where a unit has none or a reading is invalid (see :meth:`_for_gyro`)."""
        impl, om, gu = self._for_gyro(state, omega_radps)
        if gu is None:
            return self._step(state, time_s, f_g, valid, record, diagnostics, None)
        if om is None:
            om = np.full((len(time_s), len(gu), 3), np.nan)
        if len(om) != len(time_s):
            raise EstimatorError(f"omega_radps has {len(om)} rows for {len(time_s)} frames; give one row of "
                                 "gyroscope readings per frame")
        out, new_state = impl._step(state, time_s, f_g, valid, record, diagnostics, om)
        new_state["gyro_units"] = np.array(gu, dtype=int)
        return out, new_state

    def _step(self, state: dict, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray, record, diagnostics,
              omega):
        """One chunk (``omega``: (N, G, 3) rad/s for the gyroscope units ``_gidx``, or None).  ``record``: a list that receives, per frame, ``(prediction, x, P)`` of the
        output hypothesis (``prediction = (F, x_pred, P_pred)``, or None during a start-up bank),
        for :meth:`smooth`.  ``diagnostics``: a list that receives, per frame, a dict with
        ``nis_m`` (this frame's normalised innovation squared per measurement, NaN in a bank or
        without data), ``nis`` (its running mean), ``bank`` (hypotheses), ``restart`` (bool: the
        filter restarted at this frame), ``inconsistent`` (bool: the innovation exceeded its
        chi-square level at ``recover_p``), ``closed_form`` (bool: the output is the closed-form
        solution)."""
        n_frames = len(time_s)
        d, n = self.ndof, self.n
        q_out = np.empty((n_frames, d))
        sd_out = np.empty((n_frames, d))
        flags = np.zeros((n_frames, len(self.model.joints)), dtype=np.int64)
        trans = self.translating
        if trans:
            tr_out = np.empty((n_frames, 3))
            tr_sd = np.empty((n_frames, 3))
            tp, t0 = self._tr_p, self._t0
        x, P, ll, t_prev, k = state["x"], state["P"], state["loglik"], state["t"], int(state["k"])
        nis = float(state["nis"])
        k0, dt_reg, bad = int(state.get("k0", 0)), state.get("dt"), int(state.get("bad", 0))
        q_good = state.get("q_good")
        q_good = None if q_good is None else np.array(q_good, float)
        restart = bool(state.get("restart", False))
        restarts = int(state.get("restarts", 0))
        K_units = len(self.model.units)
        alpha = np.array(state.get("alpha", np.ones(K_units)), float)      # noise scale per unit (adapted)
        n_alpha = int(state.get("n_alpha", 0))
        beta = np.array(state.get("beta", np.ones(d)), float)             # process-noise scale per DOF
        rho = np.array(state.get("rho", np.ones(d)), float)
        W = self._lock_frames
        win = np.array(state.get("win", np.zeros((max(W, 1), 2))), float)  # (nis, m) ring buffer
        win_i = int(state.get("win_i", 0))
        lost = bool(state.get("lost", False))
        lost_mon = bool(state.get("lost_mon", False))
        reset_left = int(state.get("reset_left", 0))
        dis = int(state.get("dis", 0))
        mon_state = state.get("mon")
        mon = None
        if self.monitor is not None:
            if mon_state is None:
                mon_state = self.monitor.init_state()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                mon_out, mon_state = self.monitor.step(copy.deepcopy(mon_state), time_s, f_g, valid)
            q_cf = mon_out.q_rad
            sd_cf = mon_out.sd_rad if mon_out.sd_rad is not None else np.zeros_like(q_cf)
            bad_cf = (mon_out.joint_flags & (FLAG_MOTION | FLAG_NO_DATA | FLAG_SINGULAR)) != 0
            usable = np.isfinite(q_cf) & np.isfinite(sd_cf)
            for ji, dofs in enumerate(self._joint_dofs):
                usable[:, dofs] &= ~bad_cf[:, ji:ji + 1]
            mon = (q_cf, sd_cf, usable, self._static_residuals(q_cf, f_g, valid))
        x = None if x is None else np.array(x, float)
        P = None if P is None else np.array(P, float)
        ll = None if ll is None else np.array(ll, float)
        unobs = self._unobs
        steady = self._steady_inputs(time_s, f_g, valid, t_prev, mon, record is not None or diagnostics is not None,
                                     omega) if (self._steady_loop and n_frames) else None
        i = 0
        while i < n_frames:
            if steady is not None and x is not None and len(x) == 1:
                # the compiled loop takes the steady frames from here on (steady.py); the frames it
                # stops before are done below
                st = np.array([t_prev, k, nis, 0.0 if dt_reg is None else dt_reg, dt_reg is not None, bad, restart,
                               lost, lost_mon, dis, reset_left, n_alpha, win_i, q_good is not None], float)
                x1, P1, qg = x[0].copy(), np.ascontiguousarray(P[0]), np.zeros(d) if q_good is None else q_good.copy()
                P1 = P1.copy()
                j = self._steady_run(steady, i, t_prev, x1, P1, st, alpha, win, qg, q_out, sd_out, flags)
                if j > i and steady[-1] is not None:
                    F_s, r_xp, r_Pp, r_x, r_P, r_d = steady[-1]
                    for fi in range(i, j):
                        if record is not None:
                            record.append(((F_s[0], r_xp[fi].copy(), r_Pp[fi].copy()), r_x[fi].copy(), r_P[fi].copy()))
                        if diagnostics is not None:
                            diagnostics.append({"nis_m": float(r_d[fi, 0]), "nis": float(r_d[fi, 1]), "bank": 1,
                                                "restart": False, "inconsistent": bool(r_d[fi, 2]),
                                                "closed_form": False})
                if j > i:
                    x, P = x1[None], P1[None]
                    t_prev, k, nis = float(st[0]), int(st[1]), float(st[2])
                    dt_reg = float(st[3]) if st[4] else None
                    bad, restart, lost, lost_mon = int(st[5]), bool(st[6]), bool(st[7]), bool(st[8])
                    dis, reset_left, n_alpha, win_i = int(st[9]), int(st[10]), int(st[11]), int(st[12])
                    q_good = qg if st[13] else None
                    i = j
                    continue
            t = float(time_s[i])
            vrow = np.asarray(valid[i], bool)
            grow = None if omega is None else np.isfinite(omega[i]).all(axis=1)
            pred = None
            restarted = False
            if x is not None:
                dt = t - t_prev
                gap = self.policy.is_gap(dt, dt_reg)
                if not gap and dt > 0:
                    dt_reg = dt
                F, Q = self._FQ(dt)
                if self._adapt_q and np.any(beta != 1.0):
                    sq = np.concatenate([np.sqrt(beta)] * 3 + [np.ones(n - 3 * d)])
                    Q = Q * sq[:, None] * sq[None, :]
                x, P = predict(x, P, F, Q)
                if self._nis_gate > 0 and nis > self._nis_gate:
                    c = min(nis / self._nis_gate, self._max_inflate)
                    if self._g1 > self._g0:
                        # not the gyroscope biases (nor a free root's v_c, p_c, m, v, p): slow random
                        # walks the readings barely see; inflated every inconsistent frame they grew
                        # without bound and took up the misfit (DIODEM: -140 deg/s)
                        sc = np.full(n, math.sqrt(c))
                        sc[self._g0:] = 1.0
                        P = P * sc[:, None] * sc[None, :]
                    elif trans:
                        # the observed part only (congruence diag(sqrt(c), 1)): v_c, p_c, m, v, p are
                        # functions of the root acceleration's history, which the inflation already
                        # widens; inflated on their own they grew without bound (no reading corrects them)
                        P = P.copy()
                        P[:, :t0, :t0] *= c
                        P[:, :t0, t0:] *= math.sqrt(c)
                        P[:, t0:, :t0] *= math.sqrt(c)
                    else:
                        P = P * c
                if len(unobs):
                    v = P[:, unobs, unobs]
                    big = v > self._cap_var
                    if big.any():
                        sc = np.ones((len(x), n))
                        sc[:, unobs] = np.where(big, np.sqrt(self._cap_var / np.maximum(v, 1e-300)), 1.0)
                        P = P * sc[:, :, None] * sc[:, None, :]
                prev = q_good if q_good is not None else x[int(np.argmax(ll)) if len(x) > 1 else 0, :d]
                # lock lost: the window of innovations is inconsistent, and (with a monitor) the
                # closed form disagrees with the filter too; the restart waits for a frame at rest
                lost_now = lost_mon or (lost and (mon is None or dis > 0))
                if self._should_restart(gap, restart or lost_now, P, f_g[i], vrow, prev,
                                        None):
                    restarted = True
                    restarts += 1
                    if trans:           # the translation goes on through a restart (its own mean and covariance)
                        hb = int(np.argmax(ll)) if len(x) > 1 else 0
                        carry = (x[hb, t0:].copy(), P[hb, t0:, t0:].copy())
                    if self._gyro:      # so do the gyroscope biases and the unobservable angles' variance
                        hb = int(np.argmax(ll)) if len(x) > 1 else 0
                        g0, g1 = self._g0, self._g1
                        gcarry = (x[hb, g0:g1].copy(), P[hb, g0:g1, g0:g1].copy(), P[hb, unobs, unobs].copy())
                    x = None
                    reset_left = max(self.policy.startup_frames, 1)
                    lost = lost_mon = False
                    win[:] = 0.0
                    win_i = 0
                elif record is not None and len(x) == 1:
                    pred = (F, x[0].copy(), P[0].copy())
            first = x is None
            if first:
                x0, P0 = self._initial(f_g[i], vrow, prev if restarted else None)
                if restarted and trans:
                    x0[t0:], P0[t0:, t0:] = carry
                if restarted and self._gyro:
                    g0, g1 = self._g0, self._g1
                    x0[g0:g1], P0[g0:g1, g0:g1] = gcarry[0], gcarry[1]
                    P0[unobs, unobs] = np.maximum(gcarry[2], _UNOBS_INIT_VAR)
                x, P = self._hypotheses(x0, P0)
                ll = np.zeros(len(x))
                k0, bad, nis, restart = k, 0, 1.0, False
            t_prev = t
            H = len(x)
            nis_m = np.nan
            inconsistent = False
            extra_var = None
            if first and vrow.any():
                x, P, ll = self._first_update(x, P, f_g[i], vrow)
            elif vrow.any() or (grow is not None and grow.any()):
                if grow is None:
                    idx, R0, R_chol_T = self._rows(vrow, chol=True)
                    z = f_g[i, idx].reshape(-1)
                    h_fn = self._h_rows(idx)
                    m_gyro = 0
                else:
                    idx, gsel, R0, R_chol_T = self._rows_gyro(vrow, grow)
                    wz = omega[i, gsel]
                    z = np.concatenate([f_g[i, idx].reshape(-1), wz.reshape(-1)])
                    if self._gyro_rel > 0 and len(gsel):
                        # scale and axis errors: a noise proportional to the rate (the reading's magnitude)
                        gv = np.repeat(self._gyro_var + (self._gyro_rel * np.linalg.norm(wz, axis=1)) ** 2, 3)
                        ma = 3 * len(idx)
                        R0 = R0.copy()
                        R0[ma:, ma:] = np.diag(gv)
                        R_chol_T = R_chol_T.copy()
                        R_chol_T[ma:, ma:] = np.diag(np.sqrt(gv))
                    h_fn = self._h_rows_gyro(idx, gsel)
                    m_gyro = 3 * len(gsel)
                if H > 1:
                    if trans:
                        up = cubature_update(x[:, :t0], P[:, :t0, :t0], z, h_fn, R0, R_chol_T)
                        x, P = self._condition_translation(x, P, up)
                    else:
                        up = cubature_update(x, P, z, h_fn, R0, R_chol_T)
                        x, P = up.x, up.P
                    eps = up.nis
                    ll = ll - 0.5 * eps - np.log(np.diagonal(up.S_chol, axis1=1, axis2=2)).sum(axis=1)
                    keep = self.policy.survivors(ll, k + 1 - k0)
                    if keep is not None:         # hypotheses far behind the best: dropped (RestartPolicy.survivors)
                        x, P, ll = x[keep], P[keep], ll[keep]
                else:
                    R = R0
                    if self._adapt:
                        a = np.maximum(alpha[idx], 1.0)
                        if np.any(a != 1.0):
                            sq = np.repeat(np.sqrt(a), 3)
                            if m_gyro:
                                sq = np.concatenate([sq, np.ones(m_gyro)])
                            R = R0 * sq[:, None] * sq[None, :]
                            R_chol_T = R_chol_T * sq[None, :]
                    seen = {}
                    gate = self._robust_gate
                    P_prior = P
                    x_prior_q = x[0]

                    def reweight(innov, Pzz0, Rm, seen=seen, gate=gate):
                        S_inv = np.linalg.inv(Pzz0[0] + Rm)
                        seen["Pzz0"], seen["S_inv"] = Pzz0[0], S_inv
                        seen["nis_raw"] = nis_raw = float(innov[0] @ S_inv @ innov[0])
                        # a unit's own (marginal) statistic never exceeds the whole one's: below the
                        # gate, no unit can be above it
                        if gate <= 0 or nis_raw <= gate:
                            return Rm
                        R2, _ = huber_noise(innov, Pzz0, Rm, gate)
                        return Rm if R2 is Rm else R2[0]

                    if trans:
                        up = cubature_update(x[:, :t0], P[:, :t0, :t0], z, h_fn, R, R_chol_T,
                                             reweight=reweight)
                        x, P = self._condition_translation(x, P, up)
                        P_prior = P_prior[:, :t0, :t0]
                    else:
                        up = cubature_update(x, P, z, h_fn, R, R_chol_T, reweight=reweight)
                        x, P = up.x, up.P
                    eps = up.nis
                    m = up.innov.shape[1]
                    # consistency is judged on the innovation before the robust reweighting (which
                    # hides what it downweights): the sd scaling and the restart counters see it all
                    nis_m = min(seen["nis_raw"], float(eps[0]) * self._raw_weight) / m
                    if self._nis_gate > 0:
                        nis = self._nis_memory * nis + (1.0 - self._nis_memory) * nis_m
                    inconsistent, bad, restart = self.policy.observe(seen["nis_raw"], m, bad)
                    if self._adapt_q:
                        beta, rho = self._adapt_process(beta, rho, x_prior_q, up.x[0], P_prior[0], up.P[0], dt_reg,
                                                        n_alpha)
                    if self._adapt:
                        # the excess beyond what the estimate's own scatter explains (its sd is about
                        # sqrt(2 / (3 N)) over the N frames it averages): a consistent unit adds nothing
                        n_eff = min(n_alpha + 1.0, 2.0 * self._noise_memory_s / (dt_reg if dt_reg else 0.01))
                        ex = np.maximum(alpha[idx] - 1.0 - 3.0 * np.sqrt(2.0 / (3.0 * n_eff)), 0.0)
                        if ex.max() > 1e-3:
                            extra_var = self._mismatch_var(P_prior[0], up.Pxz[0], R0, ex)
                        alpha, n_alpha = self._adapt_noise(alpha, n_alpha, idx, up.innov[0], seen["Pzz0"], seen["S_inv"],
                                                           R, R0, dt_reg)
                    if W > 0:
                        # each frame's term capped at 4 m (four times its expectation): one outlier,
                        # which the robust update already handled, cannot fail the window alone
                        win[win_i % W] = (min(seen["nis_raw"], 4.0 * m), m)
                        win_i += 1
                        lost = win_i >= W and win[:, 0].sum() > chi2_isf(int(win[:, 1].sum()), self._lock_p)
            else:
                flags[i] |= FLAG_NO_DATA
            k += 1
            best = int(np.argmax(ll)) if H > 1 else 0
            q_out[i] = x[best, :d]
            if H > 1:
                # the bank's mixture about the output hypothesis: its own variance plus the
                # likelihood-weighted spread of the others (one frame cannot tell them apart)
                wts = np.exp(ll - ll.max())
                wts /= wts.sum()
                var = np.diagonal(P, axis1=1, axis2=2)[:, :d] + (x[:, :d] - x[best, :d]) ** 2
                sd_out[i] = np.sqrt(np.maximum(wts @ var, 0.0))
            else:
                var_i = np.diagonal(P[best])[:d]
                if extra_var is not None:
                    var_i = var_i + extra_var
                sd_out[i] = np.sqrt(np.maximum(var_i, 0.0))
            if trans:
                tr_out[i] = x[best, tp]
                if H > 1:
                    var = np.diagonal(P, axis1=1, axis2=2)[:, tp] + (x[:, tp] - x[best, tp]) ** 2
                    tr_sd[i] = np.sqrt(np.maximum(wts @ var, 0.0))
                else:
                    tr_sd[i] = np.sqrt(np.maximum(np.diagonal(P[best])[tp], 0.0))
            closed = False
            if H > 1 and self._static_startup:
                st = self._static_output(f_g[i], vrow, x[best], None if first else sd_out[i])
                if st is not None:
                    closed = True
                    q_out[i] = st[0]
                    sd_out[i] = np.where(np.isfinite(st[1]), st[1], sd_out[i])
            if H > 1 and self.policy.collapses(k - k0):
                x, P, ll = x[best:best + 1], P[best:best + 1], ll[best:best + 1]
                best = 0
            if H == 1 and self._honest_sd:
                # innovations larger than the filter expects: its covariance is too small by about
                # that factor (the running mean, or this frame's value if larger)
                scale = max(nis, nis_m) if np.isfinite(nis_m) else nis
                if scale > 1.0:
                    sd_out[i] *= np.sqrt(scale)
                    if trans:
                        tr_sd[i] *= np.sqrt(scale)
            if mon is not None and H == 1:
                consistent = not (win_i >= W > 0 and win[:, 0].sum() > chi2_isf(int(win[:, 1].sum()), 1e-2))
                dis, at_rest = self._compare(i, mon, q_out, sd_out, flags, dis, alpha, vrow, consistent)
                if dis >= max(self._lock_frames, 1) and at_rest and not consistent:
                    lost_mon, dis = True, 0
                    q_good = np.where(np.isfinite(mon[0][i]), mon[0][i], q_out[i])
            if k0 > 0 and H > 1:
                flags[i] |= FLAG_AMBIGUOUS          # a restarted bank: the branch was chosen by continuity
            if reset_left > 0:
                flags[i] |= FLAG_RESET              # lock lost: restarted from the closed-form solution
                reset_left -= 1
            if bad == 0 and not lost and not lost_mon:
                q_good = q_out[i].copy()
            if record is not None:
                record.append((pred, x[best].copy(), P[best].copy()))
            if diagnostics is not None:
                diagnostics.append({"nis_m": nis_m, "nis": nis, "bank": H, "restart": restarted,
                                    "inconsistent": inconsistent, "closed_form": closed})
            i += 1
        t_start = state.get("t_start")
        if self._gyro and len(unobs) and n_frames:
            # an angle only the gyroscopes see: at least the drift allowed since the start (the
            # filter's own variance learnt the common vertical bias too well on a free root: 10 deg
            # off after 20 s with an sd of 3.5)
            if t_start is None:
                t_start = float(time_s[0])
            floor = self._drift * (np.asarray(time_s, float) - t_start)
            sd_out[:, unobs] = np.maximum(sd_out[:, unobs], floor[:, None])
        flags = self._flags(flags, q_out, sd_out, valid)
        if len(unobs) and not self._gyro:
            q_out[:, unobs] = np.nan
        new_state = {"x": None if x is None else x.copy(), "P": None if P is None else P.copy(),
                     "loglik": None if ll is None else ll.copy(), "t": t_prev, "k": k, "nis": nis, "k0": k0,
                     "dt": dt_reg, "bad": bad, "q_good": None if q_good is None else q_good.copy(),
                     "restart": restart, "restarts": restarts, "alpha": alpha.copy(), "n_alpha": n_alpha,
                     "win": win.copy(), "win_i": win_i, "lost": lost, "lost_mon": lost_mon, "reset_left": reset_left, "dis": dis,
                     "mon": mon_state, "beta": beta.copy(), "rho": rho.copy()}
        if self._gyro and t_start is not None:
            new_state["t_start"] = float(t_start)
        if trans and self.reports_translation:
            return MethodOutput(q_out, sd_out, flags, tr_out, tr_sd), new_state
        return MethodOutput(q_out, sd_out, flags), new_state

    def _steady_inputs(self, time_s, f_g, valid, t_prev, mon, recording: bool = False, omega=None):
        """What :func:`accmocap.estimate.steady.steady_run` needs for this chunk, or None where this
        method never uses it (numba absent or off, a free root's translation, ``adapt_process``, joints
        the lean sensor model hands to the general one).  ``omega``: the gyroscope readings of a
        gyroscope variant (N, G, 3) rad/s."""
        if not jit_enabled() or self.translating or self._adapt_q or self.h._general or (self._gyro != (omega is not None)):
            return None
        consts = self._steady_consts
        if consts is None:
            h = self.h
            sf = (h._k_parent, h._k_origin, h._k_off, h._k_nax, h._k_axes, h._k_useg, h._k_upos, h._k_uRT,
                  np.ascontiguousarray(h._g_hat, dtype=float), 1.0 / G0_MPS2)
            W = self._lock_frames
            # the window's chi-square levels for every possible sum of its measurement counts (the values
            # chi2_isf gives, element by element)
            top = max(W, 1) * 3 * (len(self.model.units) + len(self._gidx))
            chi2_lock, chi2_cons = _chi2_table(self._lock_p, top), _chi2_table(1e-2, top)
            c = np.array([self.ndof, self.policy.gap_frames, self._nis_gate, self._max_inflate, self._cap_var,
                          self.moving_root, self.estimate_bias, self._b0, self._adapt, self._robust_gate,
                          self._raw_weight, self._nis_memory, self.policy.recover_frames, self._noise_memory_s,
                          W, self._honest_sd, self._mon_sigma, self._persist, self._lock_frames], float)
            mask = np.zeros((len(self._joint_dofs), self.ndof), bool)
            for ji, dofs in enumerate(self._joint_dofs):
                mask[ji, dofs] = True
            consts = self._steady_consts = (sf, c, np.ascontiguousarray(self._unobs, dtype=np.int64),
                                            np.ascontiguousarray(self._alpha_max, dtype=float),
                                            np.ascontiguousarray(self._P0_inv, dtype=float), chi2_lock, chi2_cons,
                                            mask, np.array([FLAG_RESET, FLAG_DISAGREE], dtype=np.int64))
        n_frames = len(time_s)
        ts = np.ascontiguousarray(time_s, dtype=float)
        # each frame's step, rounded as the F, Q cache keys it (the previous frame's time: t_prev)
        prev = np.empty(n_frames)
        prev[0] = np.nan if t_prev is None else t_prev
        prev[1:] = ts[:-1]
        keys = np.array([round(float(a) - float(b), 12) if b == b else np.nan for a, b in zip(ts, prev)])
        if mon is not None:
            q_cf, sd_cf, usable, e_st = (np.ascontiguousarray(mon[0], dtype=float),
                                        np.ascontiguousarray(mon[1], dtype=float),
                                        np.ascontiguousarray(mon[2], dtype=bool), np.ascontiguousarray(mon[3], dtype=float))
        else:
            q_cf = sd_cf = np.zeros((n_frames, self.ndof))
            usable = np.zeros((n_frames, self.ndof), bool)
            e_st = np.zeros((n_frames, len(self.model.units)))
        rec = None
        if recording:        # per frame: the prediction, the update and (nis_m, nis, inconsistent)
            n = self.n
            rec = ([None], np.empty((n_frames, n)), np.empty((n_frames, n, n)), np.empty((n_frames, n)),
                   np.empty((n_frames, n, n)), np.empty((n_frames, 3)))
        if omega is not None:
            om = np.ascontiguousarray(omega, dtype=float)
            gvalid = np.isfinite(om).all(axis=2)
        else:
            om, gvalid = np.zeros((n_frames, 0, 3)), np.zeros((n_frames, 0), bool)
        return (consts, ts, np.ascontiguousarray(f_g, dtype=float), np.ascontiguousarray(valid, dtype=bool), keys,
                mon is not None, q_cf, sd_cf, usable, e_st, (om, gvalid), rec)

    def _steady_run(self, steady, i, t_prev, x1, P1, st, alpha, win, q_good, q_out, sd_out, flags) -> int:
        """Run the compiled steady loop from frame ``i`` (state in ``x1, P1, st, alpha, win, q_good``,
        updated in place); returns the first frame it did not do (``i`` where it did none)."""
        from .steady import steady_run
        consts, ts, f_g, valid, keys, mon_on, q_cf, sd_cf, usable, e_st, (om, gvalid), rec = steady
        sf, c, unobs, alpha_max, P0_inv, chi2_lock, chi2_cons, mask, flag_bits = consts
        pat = valid[i]
        if not pat.any() or not np.isfinite(keys[i]):
            return i
        if self._gyro:
            gpat = gvalid[i]
            idx, gsel, R0, Rct = self._rows_gyro(pat, gpat)
            gy = (True, om, gvalid, gpat, np.ascontiguousarray(gsel, dtype=np.int64),
                  np.ascontiguousarray(self._gidx[gsel], dtype=np.int64), int(self._g0), int(self._g1),
                  float(self._gyro_var), float(self._gyro_rel))
            m = 3 * len(idx) + 3 * len(gsel)
        else:
            idx, R0, Rct = self._rows(pat, chol=True)
            e0 = np.zeros(0, dtype=np.int64)
            gy = (False, om, gvalid, np.zeros(0, bool), e0, e0, 0, 0, 0.0, 0.0)
            m = 3 * len(idx)
        F, Q = self._FQ(float(ts[i]) - t_prev)
        fq_ok = keys == keys[i]
        chi2_rec = chi2_isf(m, self.policy.recover_p) if self.policy.recover_frames > 0 else 0.0
        if rec is not None:
            rec[0][0] = F
            rec_arrays = (True,) + rec[1:]
        else:
            z1, z3 = np.empty((0, 0)), np.empty((0, 0, 0))
            rec_arrays = (False, z1, z3, z1, z3, z1)
        return int(steady_run(i, ts, f_g, valid, pat, fq_ok, x1, P1, F, Q, st, alpha, win, q_good,
                              np.ascontiguousarray(idx, dtype=np.int64), R0, np.ascontiguousarray(Rct), sf, c, unobs,
                              alpha_max, P0_inv, chi2_rec, chi2_lock, chi2_cons, chi2_isf(3 * len(idx), 1e-3), mon_on, q_cf,
                              sd_cf, usable, e_st, mask, q_out, sd_out, flags, flag_bits, *rec_arrays, gy))

    def _flags(self, flags, q_out, sd_out, valid):
        """Add the per-joint flag bits that follow from the angles, sds and unit validity."""
        unobs = self._unobs
        lim = self._limits
        out_lim = (q_out < lim[:, 0] - 1e-9) | (q_out > lim[:, 1] + 1e-9)
        big_sd = sd_out > self._sing_sd
        valid = np.asarray(valid, bool)
        unobs_set = set(unobs.tolist())
        for ji, (dofs, units) in enumerate(zip(self._joint_dofs, self._joint_units)):
            flags[:, ji] |= np.where(big_sd[:, dofs].any(axis=1), FLAG_SINGULAR, 0)
            obs = [j for j in dofs if j not in unobs_set]
            if obs:
                flags[:, ji] |= np.where(out_lim[:, obs].any(axis=1), FLAG_OUT_OF_LIMITS, 0)
            if units:
                flags[:, ji] |= np.where(~valid[:, units].all(axis=1), FLAG_UNIT_EXCLUDED, 0)
        return flags

    def smooth(self, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray | None = None,
               omega_radps: np.ndarray | None = None) -> MethodOutput:
        """Offline: the filter forward (with the gyroscope readings ``omega_radps`` (N, K, 3) rad/s
        where given, as :meth:`step`), then a Rauch-Tung-Striebel pass backward."""
        impl, om, gu = self._for_gyro(self.init_state(), omega_radps)
        return impl._smooth(time_s, f_g, valid, om)

    def _smooth(self, time_s: np.ndarray, f_g: np.ndarray, valid, omega) -> MethodOutput:
        """Offline: the filter forward, then a Rauch-Tung-Striebel pass backward (fixed interval).

        Uses every frame for every estimate, so it is not a streaming method (not registered as
        one).  Frames of a start-up bank keep their filtered values; a restart ends a segment at
        the last consistent frame (the inconsistent frames before it keep their filtered values).
        The sd is the smoothed covariance's, not scaled by the innovations.  Returns a
        :class:`MethodOutput` like :meth:`step`.
        """
        out, xs, Ps = self._smoothed(time_s, f_g, valid, omega)
        d = self.ndof
        q = xs[:, :d].copy()
        sd = np.sqrt(np.maximum(np.diagonal(Ps, axis1=1, axis2=2)[:, :d], 0.0))
        if self._gyro and len(self._unobs) and len(time_s):
            floor = self._drift * (np.asarray(time_s, float) - float(time_s[0]))
            sd[:, self._unobs] = np.maximum(sd[:, self._unobs], floor[:, None])
        valid = np.ones(np.shape(f_g)[:2], bool) if valid is None else np.asarray(valid, bool)
        flags = out.joint_flags & (FLAG_NO_DATA | FLAG_UNIT_EXCLUDED | FLAG_AMBIGUOUS)
        flags = self._flags(flags, q, sd, valid)
        if len(self._unobs) and not self._gyro:
            q[:, self._unobs] = np.nan
        if self.reports_translation:
            tp = self._tr_p
            return MethodOutput(q, sd, flags, xs[:, tp].copy(),
                                np.sqrt(np.maximum(np.diagonal(Ps, axis1=1, axis2=2)[:, tp], 0.0)))
        return MethodOutput(q, sd, flags)

    def smooth_states(self, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray | None = None):
        """Offline, as :meth:`smooth`: the smoothed angles, rates and accelerations ``(q_rad, qd_radps,
        qdd_radps2)``, each (N, D) (the state's first ``3 D`` entries; unobservable angles are not set to
        NaN here), and their standard deviations ``(sd_q, sd_qd, sd_qdd)`` from the smoothed covariance."""
        _, xs, Ps = self._smoothed(time_s, f_g, valid)
        d = self.ndof
        sd = np.sqrt(np.maximum(np.diagonal(Ps, axis1=1, axis2=2)[:, :3 * d], 0.0))
        return (xs[:, :d], xs[:, d:2 * d], xs[:, 2 * d:3 * d]), (sd[:, :d], sd[:, d:2 * d], sd[:, 2 * d:])

    def predictions(self, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray | None = None):
        """The forward pass's one-step predictions: ``(x_pred (N, n), P_pred (N, n, n), has (N,) bool)``,
        the state and covariance of each frame predicted from the frame before (the state's first ``3 D``
        entries: angles rad, rates rad/s, accelerations rad/s^2), ``has`` False where there is none (the
        start-up bank's frames and restarts; zeros there).  With the readings, they give the filter's
        innovations, whose sum of squares weighted by their covariance is the readings' likelihood under
        the filter's model (the prediction-error criterion of :func:`accmocap.calibrate.geometry.calibrate_geometry_accel`)."""
        f_g = np.asarray(f_g, float)
        valid = np.ones(f_g.shape[:2], bool) if valid is None else np.asarray(valid, bool)
        rec: list = []
        self._step(self.init_state(), time_s, f_g, valid, rec, [], None)
        N = len(rec)
        xp, Pp, has = np.zeros((N, self.n)), np.zeros((N, self.n, self.n)), np.zeros(N, bool)
        for i, r in enumerate(rec):
            if r[0] is not None:                 # (F, x_pred, P_pred) into frame i
                xp[i], Pp[i], has[i] = r[0][1], r[0][2], True
        return xp, Pp, has

    def _smoothed(self, time_s, f_g, valid, omega=None):
        """The forward pass's output, and the smoothed states (N, n) and covariances (N, n, n)
        (``omega``: the gyroscope readings, for a method built for them; see :meth:`smooth`)."""
        f_g = np.asarray(f_g, float)
        valid = np.ones(f_g.shape[:2], bool) if valid is None else np.asarray(valid, bool)
        rec: list = []
        diag: list = []
        out, _ = self._step(self.init_state(), time_s, f_g, valid, rec, diag, omega)
        xs = np.array([r[1] for r in rec])
        Ps = np.array([r[2] for r in rec])
        # a restart ends a segment at the last consistent frame: the inconsistent frames before it
        # keep their filtered values and are not smoothed into the frames before them
        cut = np.zeros(len(rec) + 1, bool)
        for r_i in [i for i, g in enumerate(diag) if g["restart"]]:
            j = r_i - 1
            while j > 0 and diag[j]["inconsistent"]:
                cut[j] = True
                j -= 1
        for i in range(len(rec) - 2, -1, -1):
            pred = rec[i + 1][0]
            if pred is None or cut[i + 1]:    # frame i ends a segment (a start-up bank or a restart follows)
                continue
            F, xp, Pp = pred
            G = np.linalg.solve(Pp, F @ rec[i][2]).T              # P_f F^T P_pred^-1
            xs[i] = rec[i][1] + G @ (xs[i + 1] - xp)
            Ps[i] = rec[i][2] + G @ (Ps[i + 1] - Pp) @ G.T
        return out, xs, Ps
