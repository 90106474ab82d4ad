"""``hybrid``: the default for accelerometer-only recordings.  The gravity method with its honest sd,
and the model-based filter's angles only in motion, where the two agree.

Why (measured, ``docs/trust.md``): on recordings the simulator did not make (RepoIMU, DIODEM,
OpenAXES, BROAD) and on the 300-case trust family, the closed-form gravity method is the most
accurate method in most cases and, with the motion and mounting terms in its sd
(:class:`accmocap.methods.gravity.GravityMethod`), its sd covers its errors; the model-based filter
is the most accurate in fast motion, where gravity's error is the motion itself, but it can lose
lock and then stays confident.  So the decision is made per frame, by evidence:

* ``explains``: both estimates are put through the same Newton-Euler sensor model: gravity's angles
  with the chain at rest (zero rates and accelerations), the filter's whole state (angles, rates,
  accelerations).  Their misfits are the mean squared differences (g^2 per axis) between the
  predicted and the measured readings of the frame's valid units.  The filter explains the frame
  where gravity's misfit exceeds the noise's chi-square 99.9 % level (the chain is in motion, or
  something gravity cannot explain happened) and the filter's misfit is at most ``1 /
  motion_ratio`` of gravity's.  A filter that lost lock predicts readings it does not see, and
  fails this test whatever its sd says.
* ``agree``: on every DOF that both estimate, ``|q_model - q_gravity| <= agree_sigma *
  sqrt(sd_model^2 + sd_gravity^2)``.

The frame is the filter's (angles, sd and flags) where it explains the frame and every DOF agrees;
otherwise it is gravity's.  A joint whose DOFs disagree carries ``FLAG_DISAGREE`` (the output is then
gravity's: a direct measurement that cannot lose lock), so where the two estimates part the output
says so.  The filter keeps running throughout (with its own closed-form monitor and restarts); its
restarts are the summary's ``resets``.  Every part is causal and chunk-exact, so batch equals
stream; :meth:`HybridMethod.smooth` uses the filter's offline smoother instead of its forward pass.
"""

from __future__ import annotations

import numpy as np

from ..angles.solve import FLAG_DISAGREE
from ..errors import MethodError
from ..methods.gravity import MOTION_TAU_S, MOUNTING_SD_DEG, GravityMethod, MethodOutput
from ..model.body import BodyModel

__all__ = ["HybridMethod", "AGREE_SIGMA", "MOTION_RATIO"]

AGREE_SIGMA = 3.0
"""Joint sd within which the filter and gravity agree (a 3-sigma test per DOF)."""
MOTION_RATIO = 4.0
"""The filter's misfit must be at most 1/this of gravity's for the frame to be the filter's."""
GATE_999_3 = 5.42
"""Chi-square 99.9 % level of 3 degrees of freedom, per degree of freedom (16.27 / 3)."""

_GRAVITY_OPTIONS = ("motion_tau_s", "mounting_sd_deg")


class HybridMethod:
    """Gravity with honest sd, and the model-based filter in motion where they agree (module docstring).

    Options: ``noise_cov_g2`` (both), ``motion_tau_s`` and ``mounting_sd_deg`` (the gravity method's),
    ``agree_sigma``, ``motion_ratio``, and every option of the model-based method
    (:class:`accmocap.estimate.ModelParams`: ``jerk_psd``, ``moving_root``, ...)."""

    name = "hybrid"

    def __init__(self, model: BodyModel, *, noise_cov_g2: dict | None = None, motion_tau_s: float = MOTION_TAU_S,
                 mounting_sd_deg: float = MOUNTING_SD_DEG, agree_sigma: float = AGREE_SIGMA,
                 motion_ratio: float = MOTION_RATIO, warn_unobservable: bool = True, **model_options):
        from ..estimate.params import ModelParams
        from .methods import _model_with_monitor
        for name, v in (("agree_sigma", agree_sigma), ("motion_ratio", motion_ratio)):
            if not (np.isfinite(v) and v > 0):
                raise MethodError(f"{name} must be a positive number, got {v!r}", option=name)
        self.agree_sigma, self.motion_ratio = float(agree_sigma), float(motion_ratio)
        ModelParams.from_options(dict(model_options))            # unknown names refused here, by the model method
        self.model = model
        self._g = GravityMethod(model, noise_cov_g2=noise_cov_g2, motion_tau_s=motion_tau_s,
                                mounting_sd_deg=mounting_sd_deg, warn_unobservable=warn_unobservable)
        self._m = _model_with_monitor(model, noise_cov_g2=noise_cov_g2, warn_unobservable=False, **model_options)
        # the units' mean per-axis noise variance (g^2): the misfit gravity's rest model leaves at rest
        self._noise_var = (float(np.trace(self._g.noise_cov_g2_units, axis1=1, axis2=2).mean() / 3.0)
                           if model.units else 0.0)
        self._joint_of = np.array([ji for ji, j in enumerate(model.joints) for _ in range(j.ndof)], dtype=int)

    def init_state(self) -> dict:
        return {"g": self._g.init_state(), "m": self._m.init_state(),
                "restarts": 0}

    def _misfits(self, f_g, valid, q_g, X):
        """Per frame: the mean squared misfit (g^2 per axis) of gravity's angles at rest and of the
        filter's states ``X`` (N, n), over the valid units."""
        d = self.model.ndof
        h = self._m.h
        with np.errstate(invalid="ignore", over="ignore"):
            q0 = np.where(np.isfinite(q_g), q_g, 0.0)
            z = np.zeros_like(q0)
            root = X[:, 3 * d:3 * d + 3] if self._m.moving_root else None
            out = []
            for pred in (h(q0, z, z, None), h(X[:, :d], X[:, d:2 * d], X[:, 2 * d:3 * d], root)):
                r = np.where(valid[..., None], f_g - pred, 0.0)
                r = np.nan_to_num(r, nan=0.0, posinf=1e6, neginf=1e6)
                out.append((r * r).sum(axis=(1, 2)) / np.maximum(3 * valid.sum(axis=1), 1))
        return out

    def _combine(self, og: MethodOutput, om: MethodOutput, mis_g, mis_m) -> MethodOutput:
        qg, sg, qm, sm = og.q_rad, og.sd_rad, om.q_rad, om.sd_rad
        with np.errstate(invalid="ignore"):
            both = np.isfinite(qg) & np.isfinite(sg)
            diff = np.abs((qm - qg + np.pi) % (2 * np.pi) - np.pi)
            agree = diff <= self.agree_sigma * np.sqrt(sm * sm + sg * sg)          # False where the filter is NaN
            dis = both & ~agree
        explains = (mis_g > GATE_999_3 * self._noise_var) & (self.motion_ratio * mis_m <= mis_g)
        use = explains & ~dis.any(axis=1)                                        # (N,) the filter's frames
        q = np.where(use[:, None], qm, qg)
        sd = np.where(use[:, None], sm, sg)
        q[~np.isfinite(qg)] = np.nan                     # what gravity cannot observe stays NaN (and its sd)
        sd[~np.isfinite(qg)] = sg[~np.isfinite(qg)]
        flags = np.where(use[:, None], om.joint_flags, og.joint_flags)
        nj = flags.shape[1]
        dis_j = np.zeros((len(q), nj), bool)
        for k, ji in enumerate(self._joint_of):
            dis_j[:, ji] |= dis[:, k]
        flags = flags | np.where(dis_j, FLAG_DISAGREE, 0)
        # a free root's translation is the filter's alone (gravity has none): passed on as it is
        return MethodOutput(q, sd, flags.astype(np.int64, copy=False), om.translation_m, om.translation_sd_m)

    def step(self, state: dict, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray):
        f_g, valid = np.asarray(f_g, float), np.asarray(valid, bool)
        og, sg = self._g.step(state["g"], time_s, f_g, valid)
        rec: list = []
        om, sm = self._m.step(state["m"], time_s, f_g, valid, record=rec)
        X = np.array([r[1] for r in rec]).reshape(len(time_s), -1)
        mis_g, mis_m = self._misfits(f_g, valid, og.q_rad, X)
        return self._combine(og, om, mis_g, mis_m), {"g": sg, "m": sm, "restarts": sm.get("restarts", 0)}

    def smooth(self, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray | None = None) -> MethodOutput:
        """Offline: the filter's Rauch-Tung-Striebel smoother in place of its forward pass."""
        f_g = np.asarray(f_g, float)
        valid = np.ones(f_g.shape[:2], bool) if valid is None else np.asarray(valid, bool)
        og, _ = self._g.step(self._g.init_state(), time_s, f_g, valid)
        rec: list = []
        self._m.step(self._m.init_state(), time_s, f_g, valid, record=rec)
        X = np.array([r[1] for r in rec]).reshape(len(time_s), -1)
        mis_g, mis_m = self._misfits(f_g, valid, og.q_rad, X)
        return self._combine(og, self._m.smooth(time_s, f_g, valid), mis_g, mis_m)
