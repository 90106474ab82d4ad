"""The capture method's options under the names the command line uses (``capture``, ``stream``,
``batch``), their validation, and the noise file that carries a noise estimate from one command to
another (``docs/model-based.md``, "Options").

=================  ==========================================  ===========================================
command line       meaning                                     method keyword
=================  ==========================================  ===========================================
``--noise-mg X``   white measurement noise per axis, mg,       ``noise_cov_g2 = {unit: (X/1000)^2 I}``
                   every unit (every method)
``--noise FILE``   per-unit noise covariances (g^2), a         ``noise_cov_g2`` from the file
                   ``noise.json`` that ``capture`` writes
``--process-noise  white-jerk power spectral density per DOF,  ``jerk_psd`` (model method)
P``                rad^2/s^5: larger follows faster motion,
                   smaller smooths more
``--moving-root``  estimate the root's linear acceleration     ``moving_root=True`` (model method)
``--mounting-sd    sd of each unit's residual mounting error   ``mounting_sd_deg`` (gravity, hybrid, dual, rigid;
D``                in the reported sd, deg (default 2)         ``accmocap.methods.gravity``)
``--root-prior     the moving root's acceleration prior:      ``root_prior`` (model method)
P``                ``random-walk`` (default) or ``centred``
                   (the body goes nowhere on average)
``--translation-   a free root's translation: the leak of     ``translation_tau_s`` (model method, a model
tau S``            its double integration, s (default 2)      with a ``free`` root joint)
``--translation-   a free root's acceleration prior: how far  ``translation_sd_m`` (model method, a model
sd M``             it strays from its centre, m (default 0.1)  with a ``free`` root joint)
``--smooth``       offline smoother (uses the whole           ``ModelBasedMethod.smooth`` (Rauch-Tung-
                   recording): model, hybrid, imu              Striebel), ``ImuMethod.smooth`` (forward-
                                                               backward); capture and batch only
``--dtype D``      readings taken and angles and sd given      ``dtype=D`` (gravity only;
                   as D: float64 (default) or float32          ``accmocap.methods.gravity``, docs/fusion.md)
=================  ==========================================  ===========================================

Noise, batch and stream.  Without ``--noise-mg``/``--noise`` (and no noise in the calibration),
``capture`` and ``batch`` estimate each unit's noise from the recording's static stretches, which
needs the whole recording; ``stream`` cannot, and uses the method's default.  The estimate is
therefore an explicit input: ``capture`` writes what it used to ``OUT/noise.json`` and says so,
and ``stream --noise OUT/noise.json`` (or the same ``--noise-mg`` in both) gives bit-identical
angles (``tests/test_batch_stream.py``).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import InputFileError, MethodOptionError
from ..model.body import BodyModel

__all__ = ["MethodSettings", "MethodOptionError", "read_noise_file", "write_noise_file", "model_method_defaults",
           "NOISE_FORMAT"]

NOISE_FORMAT = "accmocap-noise"
MODEL_FAMILY = ("model", "hybrid")
"""The methods that contain the model-based filter and take its options."""
ROOT_PRIORS = ("random-walk", "centred")
"""A moving root's acceleration priors (``accmocap.estimate.params.ModelParams.root_prior``)."""
SMOOTHERS = MODEL_FAMILY + ("imu",)
"""The methods with an offline smoother (``smooth``): the model-based filter's Rauch-Tung-Striebel
smoother, and the imu method's forward-backward one (``accmocap.methods.imu.ImuMethod.smooth``)."""


@dataclass(frozen=True)
class MethodSettings:
    """What the command line sets; ``None``/``False``: the method's default."""

    noise_mg: float | None = None
    noise_file: str | None = None
    process_noise: float | None = None
    moving_root: bool = False
    smooth: bool = False
    mounting_sd_deg: float | None = None
    translation_tau_s: float | None = None
    translation_sd_m: float | None = None
    root_prior: str | None = None
    dtype: str | None = None

    def __post_init__(self):
        from ..methods.gravity import DTYPES
        if self.dtype is not None and self.dtype not in DTYPES:
            raise MethodOptionError(f"dtype must be one of {', '.join(DTYPES)}, got {self.dtype!r}", option="dtype")
        if self.root_prior is not None and self.root_prior not in ROOT_PRIORS:
            raise MethodOptionError(f"root_prior must be one of {', '.join(ROOT_PRIORS)}, got {self.root_prior!r}",
                                    option="root_prior")
        for name, unit, eg in (("translation_tau_s", "seconds", "2 (the default)"),
                               ("translation_sd_m", "metres", "0.1 (the default)")):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise MethodOptionError(f"{name} must be a positive number of {unit}, got {v!r}; e.g. {eg}",
                                        option=name)
        if self.mounting_sd_deg is not None and not (math.isfinite(self.mounting_sd_deg) and self.mounting_sd_deg >= 0):
            raise MethodOptionError(f"mounting_sd_deg must be a number of degrees >= 0, got {self.mounting_sd_deg!r}; "
                                    "e.g. 2 (the default) or 0.5 after a mounting calibration", option="mounting_sd_deg")
        if self.noise_mg is not None and not (math.isfinite(self.noise_mg) and self.noise_mg > 0):
            raise MethodOptionError(f"noise_mg must be a positive number of mg (white noise per axis), "
                                    f"got {self.noise_mg!r}; e.g. 5", option="noise_mg")
        if self.noise_mg is not None and self.noise_file is not None:
            raise MethodOptionError("give either noise_mg or noise_file, not both", option="noise_mg")
        if self.process_noise is not None and not (math.isfinite(self.process_noise) and self.process_noise > 0):
            raise MethodOptionError(f"process_noise must be a positive white-jerk PSD in rad^2/s^5, got "
                                    f"{self.process_noise!r}; e.g. 2000 (the default)", option="process_noise")

    @property
    def model_only(self) -> list[str]:
        """The options set that only the model-based method has (their names here)."""
        return [n for n, on in (("process_noise", self.process_noise is not None),
                                ("moving_root", self.moving_root), ("smooth", self.smooth),
                                ("translation_tau_s", self.translation_tau_s is not None),
                                ("translation_sd_m", self.translation_sd_m is not None),
                                ("root_prior", self.root_prior is not None)) if on]

    def method_options(self, model: BodyModel, method_name: str) -> dict:
        """Keyword options for the method's constructor (``method_name`` after ``auto`` is resolved)."""
        only = [o for o in self.model_only if not (o == "smooth" and method_name in SMOOTHERS)]
        if method_name not in MODEL_FAMILY and only:
            also = " (smooth: also 'imu', on gyroscope recordings)" if "smooth" in only else ""
            raise MethodOptionError(
                f"{', '.join(only)} set(s) the model-based method, but the method is '{method_name}'; "
                f"use the method 'model' or 'hybrid'{also} (or leave these out)", option="method")
        opts: dict = {}
        if self.mounting_sd_deg is not None:
            if method_name not in ("gravity", "hybrid", "dual", "rigid"):
                raise MethodOptionError(f"mounting_sd_deg sets the closed-form methods' sd, but the method is "
                                        f"'{method_name}'; leave it out or use one of those", option="mounting_sd_deg")
            opts["mounting_sd_deg"] = float(self.mounting_sd_deg)
        if self.dtype is not None and self.dtype != "float64":
            if method_name != "gravity":
                raise MethodOptionError(f"dtype {self.dtype} is an option of the gravity method only, but the method "
                                        f"is '{method_name}'; use the method 'gravity' (or leave it out)", option="dtype")
            opts["dtype"] = self.dtype
        if self.noise_mg is not None:
            opts["noise_cov_g2"] = {u: np.eye(3) * (self.noise_mg / 1000.0) ** 2 for u in model.unit_names}
        elif self.noise_file is not None:
            opts["noise_cov_g2"] = read_noise_file(self.noise_file, model)
        if self.process_noise is not None:
            opts["jerk_psd"] = float(self.process_noise)
        if self.moving_root:
            opts["moving_root"] = True
        if self.root_prior is not None:
            if not self.moving_root and not any(j.free for j in model.joints):
                raise MethodOptionError("root_prior is the moving root's acceleration prior; give it with "
                                        "moving_root (--moving-root), or leave it out", option="root_prior")
            opts["root_prior"] = self.root_prior
        for name in ("translation_tau_s", "translation_sd_m"):
            v = getattr(self, name)
            if v is None:
                continue
            if not any(j.free for j in model.joints):
                raise MethodOptionError(f"{name} sets a free root's translation, but model '{model.name}' has no "
                                        "free root joint (`free = true` on its root joint, docs/formats.md); "
                                        "leave it out", option=name)
            opts[name] = float(v)
        return opts

    def to_summary(self) -> dict:
        """For ``summary.json``: what was set and the defaults of what was not."""
        d = asdict(self)
        d["defaults"] = model_method_defaults()
        return d


def model_method_defaults() -> dict:
    """The model-based method's defaults of the options above, read from its parameters
    (:class:`accmocap.estimate.params.ModelParams`, so they cannot drift from the code)."""
    from ..estimate.params import ModelParams
    from ..fuse.noise import DEFAULT_NOISE_SD_MG
    p = ModelParams()
    from ..methods.gravity import MOUNTING_SD_DEG
    return {"noise_mg": DEFAULT_NOISE_SD_MG, "process_noise_rad2ps5": float(np.asarray(p.jerk_psd, float)),
            "moving_root": bool(p.moving_root), "smooth": False, "mounting_sd_deg": MOUNTING_SD_DEG,
            "translation_tau_s": float(p.translation_tau_s), "translation_sd_m": float(p.translation_sd_m),
            "root_prior": p.root_prior, "dtype": "float64"}


def write_noise_file(path: str | Path, cov_g2: dict, source: str) -> None:
    """Write per-unit noise covariances (g^2, unit frames) as ``noise.json`` (``docs/formats.md``)."""
    units = {u: {"cov_g2": np.asarray(Q, float).tolist(), "sd_mg": (np.sqrt(np.diag(Q)) * 1e3).tolist()}
             for u, Q in cov_g2.items()}
    Path(path).write_text(json.dumps({"format": NOISE_FORMAT, "version": 1, "source": source, "units": units},
                                     indent=2))


def read_noise_file(path: str | Path, model: BodyModel) -> dict:
    """``{unit: (3, 3) g^2}`` from a ``noise.json``; every unit of the model must be in it."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as exc:
        raise InputFileError(f"noise file '{p}': cannot read it ({exc.strerror or exc}); give the noise.json "
                             "that `accmocap capture` wrote") from None
    except ValueError as exc:
        raise MethodOptionError(f"noise file '{p}': not JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != NOISE_FORMAT or not isinstance(data.get("units"), dict):
        raise MethodOptionError(f"noise file '{p}': not an accmocap noise file (expected \"format\": "
                                f"\"{NOISE_FORMAT}\" and \"units\"); `accmocap capture` writes one as OUT/noise.json")
    out = {}
    for u in model.unit_names:
        entry = data["units"].get(u)
        if entry is None:
            raise MethodOptionError(f"noise file '{p}': no entry for unit '{u}' of model '{model.name}' "
                                    f"(it has {', '.join(data['units']) or 'none'})")
        try:
            Q = np.asarray(entry["cov_g2"], float)
        except (KeyError, TypeError, ValueError):
            Q = np.full(1, np.nan)
        if Q.shape != (3, 3) or not np.all(np.isfinite(Q)) or not np.allclose(Q, Q.T, atol=1e-15) \
                or np.linalg.eigvalsh(Q).min() <= 0:
            raise MethodOptionError(f"noise file '{p}', unit '{u}': 'cov_g2' must be a symmetric positive "
                                    "definite 3x3 matrix in g^2")
        out[u] = Q
    return out
