"""The options of the model-based estimator as one frozen, validated dataclass.

:class:`ModelParams` holds every option of :class:`accmocap.estimate.ModelBasedMethod`, under the
keyword names the method has always taken (so ``ModelBasedMethod(model, jerk_psd=500)`` and
``ModelBasedMethod(model, params=ModelParams(jerk_psd=500))`` are the same).  Construction checks
each value and raises :class:`EstimatorError` naming the option, its unit and what it got.
:func:`ModelParams.from_options` turns a ``{name: value}`` dict into parameters and refuses a name
that is not a field, listing the valid ones (the capture registry uses the field names to check a
method's options before it builds the method).

Options that depend on the body model (``noise_cov_g2`` names units) are checked against the model
by the method.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..errors import EstimatorError  # noqa: F401 (defined in errors.py, importable here too)

__all__ = ["ModelParams", "EstimatorError"]


def _positive(name: str, value, unit: str, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise EstimatorError(f"{name} must be a number ({unit}), got {value!r}") from None
    ok = np.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        raise EstimatorError(f"{name} must be {'>= 0' if allow_zero else 'positive'} ({unit}), got {value!r}")
    return v


@dataclass(frozen=True)
class ModelParams:
    """Every option of the model-based estimator (see :class:`ModelBasedMethod` for what each does).

    Units: deg, deg/s, deg/s^2 for the ``*_deg*`` fields; rad^2/s^5 for ``jerk_psd``;
    (m/s^2)^2/s for ``root_accel_psd``; g^2 for ``noise_cov_g2``; g^2/s for ``bias_psd_g2ps``;
    mg for ``init_bias_sd_mg``; frames for ``*_frames``; probabilities for ``*_p``; seconds for ``*_s``.

    ``estimate_translation`` (a model whose only root joint is free; no effect otherwise): estimate
    the root's linear acceleration under a prior that the root stays near a centre (stationary sd
    ``translation_sd_m`` in m, returning over ``root_return_tau_s`` s, acceleration time constant
    ``root_accel_tau_s`` s; this replaces the random walk of ``root_accel_psd``), and report its
    translation, the acceleration through a leaky double integration with time constant
    ``translation_tau_s`` (s) (``docs/model-based.md``, "Free root translation").  ``root_prior``
    chooses the prior of a moving root that is not free (``moving_root``): ``"random-walk"`` (the
    default: the random walk of ``root_accel_psd``) or ``"centred"`` (the free root's prior above, with
    ``translation_sd_m``, ``root_return_tau_s`` and ``root_accel_tau_s``; no translation is reported,
    the model having no translation columns; ``docs/model-based.md``, "A moving root").

    Gyroscopes (``docs/model-based.md``, "Gyroscopes"; used where the recording carries them and
    ``use_gyro``): white noise ``gyro_noise_dps`` (deg/s sd per axis) plus ``gyro_rate_error_pct`` (%
    of the reading's magnitude, sd per axis: scale and axis errors); ``estimate_gyro_bias`` (None:
    True wherever gyroscopes are used) adds a bias state per gyroscope axis, a random walk of PSD
    ``gyro_bias_psd_dps2ps`` ((deg/s)^2/s) starting at zero with sd ``init_gyro_bias_sd_dps`` (deg/s);
    an angle gravity cannot observe is reported with an sd of at least ``gyro_heading_drift_dps`` (deg/s)
    times the time since the filter started.
    """

    noise_cov_g2: dict | None = None
    jerk_psd: object = 2.0e3
    moving_root: bool = False
    root_accel_psd: float = 50.0
    root_prior: str = "random-walk"
    init_sd_deg: float = 20.0
    init_rate_sd_degps: float = 60.0
    init_accel_sd_degps2: float = 600.0
    init_root_sd_mps2: float = 1.0
    singular_sd_deg: float = 5.0
    unobservable_sd_cap_deg: float = 180.0
    startup_frames: int = 25
    startup_rate_degps: float = 150.0
    startup_prune_nats: float = 1000.0
    nis_gate: float = 3.0
    nis_memory: float = 0.9
    max_inflate: float = 1.5
    estimate_bias: bool = False
    init_bias_sd_mg: float = 20.0
    bias_psd_g2ps: float = 1e-8
    warn_unobservable: bool = True
    recover_frames: int = 5
    recover_p: float = 1e-6
    gap_frames: float = 5.0
    static_startup: bool = True
    honest_sd: bool = True
    adapt_noise: bool = True
    noise_memory_s: float = 5.0
    noise_max_mg: float = 50.0
    robust_p: float = 1e-6
    lockloss_frames: int = 50
    lockloss_p: float = 1e-6
    monitor_sigma: float = 3.0
    adapt_process: bool = False
    process_memory_s: float = 2.0
    process_scale_min: float = 0.01
    process_scale_max: float = 10.0
    estimate_translation: bool = True
    translation_tau_s: float = 2.0
    translation_sd_m: float = 0.1
    root_return_tau_s: float = 0.5
    root_accel_tau_s: float = 0.05
    use_gyro: bool = True
    gyro_noise_dps: float = 0.3
    gyro_rate_error_pct: float = 5.0
    estimate_gyro_bias: object = None
    init_gyro_bias_sd_dps: float = 2.0
    gyro_bias_psd_dps2ps: float = 1e-4
    gyro_heading_drift_dps: float = 0.5

    def __post_init__(self):
        jerk = np.asarray(self.jerk_psd, float) if not isinstance(self.jerk_psd, str) else np.array(np.nan)
        if jerk.ndim > 1 or np.any(~np.isfinite(jerk)) or np.any(jerk <= 0):
            raise EstimatorError(f"jerk_psd must be positive (rad^2/s^5, a number or one per DOF), got {self.jerk_psd!r}")
        if not (isinstance(self.root_accel_psd, (int, float)) and self.root_accel_psd > 0):
            raise EstimatorError(f"root_accel_psd must be positive ((m/s^2)^2/s), got {self.root_accel_psd!r}")
        for name, unit in (("init_sd_deg", "deg"), ("init_rate_sd_degps", "deg/s"),
                           ("init_accel_sd_degps2", "deg/s^2"), ("init_root_sd_mps2", "m/s^2"),
                           ("singular_sd_deg", "deg"), ("unobservable_sd_cap_deg", "deg"),
                           ("init_bias_sd_mg", "mg"), ("max_inflate", "a factor")):
            _positive(name, getattr(self, name), unit)
        for name, unit in (("startup_rate_degps", "deg/s"), ("nis_gate", "0: off"),
                           ("startup_prune_nats", "nats of log-likelihood behind the best; 0: off"),
                           ("bias_psd_g2ps", "g^2/s")):
            _positive(name, getattr(self, name), unit, allow_zero=True)
        if not 0.0 <= float(self.nis_memory) < 1.0:
            raise EstimatorError(f"nis_memory must be in [0, 1) (a forgetting factor per frame), got {self.nis_memory!r}")
        if not (float(self.startup_frames) == int(self.startup_frames) and int(self.startup_frames) >= 0):
            raise EstimatorError(f"startup_frames must be a whole number >= 0 (frames), got {self.startup_frames!r}")
        if int(self.recover_frames) < 0 or not 0.0 < float(self.recover_p) < 1.0:
            raise EstimatorError(f"recover_frames must be >= 0 (0: off) and recover_p in (0, 1), got "
                                 f"{self.recover_frames!r}, {self.recover_p!r}")
        _positive("noise_memory_s", self.noise_memory_s, "s")
        _positive("noise_max_mg", self.noise_max_mg, "mg per axis, the largest adapted noise")
        if not 0.0 <= float(self.robust_p) < 1.0:
            raise EstimatorError(f"robust_p must be in [0, 1) (0: no robust update), got {self.robust_p!r}")
        if int(self.lockloss_frames) < 0 or not 0.0 < float(self.lockloss_p) < 1.0:
            raise EstimatorError(f"lockloss_frames must be >= 0 (0: off) and lockloss_p in (0, 1), got "
                                 f"{self.lockloss_frames!r}, {self.lockloss_p!r}")
        _positive("process_memory_s", self.process_memory_s, "s")
        if not 0 < float(self.process_scale_min) <= 1.0 <= float(self.process_scale_max):
            raise EstimatorError("process_scale_min and process_scale_max must bracket 1 (factors on jerk_psd), got "
                                 f"{self.process_scale_min!r}, {self.process_scale_max!r}")
        _positive("monitor_sigma", self.monitor_sigma, "joint sd; 0: off", allow_zero=True)
        if not float(self.gap_frames) >= 0.0:
            raise EstimatorError(f"gap_frames must be >= 0 (0: off), got {self.gap_frames!r}")
        if self.root_prior not in ("random-walk", "centred"):
            raise EstimatorError(f"root_prior must be 'random-walk' or 'centred' (the moving root's acceleration "
                                 f"prior), got {self.root_prior!r}", option="root_prior")
        if not isinstance(self.estimate_translation, (bool, np.bool_)):
            raise EstimatorError(f"estimate_translation must be True or False (a free root's translation), got "
                                 f"{self.estimate_translation!r}", option="estimate_translation")
        for name, what in (("translation_tau_s", "seconds: the leak of a free root's translation, e.g. 2.0"),
                           ("translation_sd_m", "metres: how far a free root strays from its centre, e.g. 0.1"),
                           ("root_return_tau_s", "seconds: how fast a free root returns to its centre, e.g. 0.5"),
                           ("root_accel_tau_s", "seconds: a free root's acceleration's time constant, e.g. 0.05")):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not (np.isfinite(v) and v > 0):
                raise EstimatorError(f"{name} must be a positive number ({what}), got {v!r}", option=name)
        for name in ("use_gyro",):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise EstimatorError(f"{name} must be True or False, got {getattr(self, name)!r}", option=name)
        if self.estimate_gyro_bias is not None and not isinstance(self.estimate_gyro_bias, (bool, np.bool_)):
            raise EstimatorError("estimate_gyro_bias must be True, False or None (None: True wherever gyroscopes "
                                 f"are used), got {self.estimate_gyro_bias!r}", option="estimate_gyro_bias")
        for name, what, zero in (("gyro_noise_dps", "deg/s sd per axis of the gyroscope's white noise, e.g. 0.3", False),
                                 ("gyro_rate_error_pct", "% of the rate: the sd per axis of an uncalibrated "
                                  "gyroscope's scale and misalignment error, e.g. 5.0", True),
                                 ("init_gyro_bias_sd_dps", "deg/s: the prior sd of each gyroscope bias, e.g. 2.0", False),
                                 ("gyro_bias_psd_dps2ps", "(deg/s)^2/s: the gyroscope bias random walk, e.g. 1e-4", True),
                                 ("gyro_heading_drift_dps", "deg/s: the least drift assumed for an angle only the "
                                  "gyroscopes see, e.g. 0.5", True)):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not (np.isfinite(v) and (v >= 0 if zero else v > 0)):
                raise EstimatorError(f"{name} must be a {'number >= 0' if zero else 'positive number'} ({what}), "
                                     f"got {v!r}", option=name)
        if self.noise_cov_g2 is not None and not isinstance(self.noise_cov_g2, dict):
            raise EstimatorError("noise_cov_g2 must be a dict {unit name: (3, 3) covariance in g^2} or None, "
                                 f"got {type(self.noise_cov_g2).__name__}")

    @classmethod
    def option_names(cls) -> list[str]:
        """The valid option names, in declaration order."""
        return [f.name for f in fields(cls)]

    @classmethod
    def from_options(cls, options: dict) -> "ModelParams":
        """Parameters from ``{option name: value}``; an unknown name raises :class:`EstimatorError`
        naming it and listing the valid ones."""
        names = cls.option_names()
        unknown = [k for k in options if k not in names]
        if unknown:
            raise EstimatorError(f"the model-based estimator has no option {', '.join(repr(u) for u in unknown)}; "
                                 f"valid options: {', '.join(names)}")
        return cls(**options)
