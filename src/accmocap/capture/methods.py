"""Registry of capture methods.  Each method has ``name``, ``init_state()`` and
``step(state, time_s, f_g, valid) -> (MethodOutput, state)``; see ``accmocap.methods.gravity``.
A method whose ``step`` never changes the state it is given may say so with the class attribute
``state_read_only = True``: the pipeline then passes the state without a defensive copy (it copies
otherwise; ``tests/test_stream.py`` checks that no registered method changes its input state)."""

from __future__ import annotations

import dataclasses
import functools
import inspect
from typing import Callable

from ..errors import AccmocapError
from ..errors import MethodError  # noqa: F401 (defined in errors.py, importable here too)
from ..model.body import BodyModel

__all__ = ["METHODS", "register_method", "make_method", "default_method", "method_options"]

METHODS: dict[str, tuple] = {}  # name -> (factory, description, applies, rank)

MODEL_MAX_DOF = 30
"""Largest model (DOF) the model-based estimator takes: the 27-DOF fullbody preset included since its
compiled kernels (issue 17; its speed there is in docs/results.md, "Speed of the model-based method");
``auto`` still picks the closed-form methods for it."""


def register_method(name: str, factory: Callable, description: str, applies=None, rank: int = 0) -> None:
    """Add a method.  ``applies(model) -> bool`` says whether it can run on a model; among those that
    apply, ``auto`` picks the highest ``rank``."""
    METHODS[name] = (factory, description, applies or (lambda m: True), rank)


def default_method(model: BodyModel, has_gyro=None) -> str:
    """The best registered method the model's units allow.  A method whose factory says
    ``needs_gyro = True`` (``imu``) is a candidate only where ``has_gyro`` (K,) bool, from the
    recording, is given and true for every unit: accelerometer-only choices do not change."""
    gyro_all = has_gyro is not None and len(has_gyro) > 0 and bool(all(has_gyro))
    ok = [(rank, name) for name, (factory, _, applies, rank) in METHODS.items()
          if applies(model) and (gyro_all or not getattr(factory, "needs_gyro", False))]
    if not ok:
        raise MethodError(f"no capture method applies to model '{model.name}'")
    return max(ok)[1]


def make_method(name: str, model: BodyModel, **options):
    if name == "auto":
        name = default_method(model)
    if name not in METHODS:
        raise MethodError(f"unknown method '{name}'; choose one of: auto, {', '.join(METHODS)}")
    factory, _, applies, _ = METHODS[name]
    if not applies(model):
        raise MethodError(f"method '{name}' cannot run on model '{model.name}' ({model.ndof} DOF, "
                          f"{len(model.units)} units): {METHODS[name][1]}")
    check_options(name, factory, options)
    return factory(model, **options)


def method_options(factory) -> list[str] | None:
    """The option names a method factory takes: the fields of its ``Params`` dataclass where it has one
    (``factory.Params``), else the keyword parameters of its signature after the model; None where the
    signature takes ``**kwargs`` (then nothing can be checked before the call)."""
    params = getattr(factory, "Params", None)
    if params is not None and dataclasses.is_dataclass(params):
        return [f.name for f in dataclasses.fields(params)]
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return None
    names = []
    for i, (pname, par) in enumerate(sig.parameters.items()):
        if par.kind is inspect.Parameter.VAR_KEYWORD:
            return None
        if i == 0 or par.kind in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.POSITIONAL_ONLY):
            continue                                    # the model
        names.append(pname)
    return names


def check_options(name: str, factory, options: dict) -> None:
    """Refuse an option the method does not take, naming it and listing the valid ones."""
    valid = method_options(factory)
    if valid is None:
        return
    unknown = [k for k in options if k not in valid]
    if unknown:
        raise MethodError(f"method '{name}' has no option {', '.join(repr(u) for u in unknown)}; "
                          f"valid options: {', '.join(valid)}")


def best_closed_form(model: BodyModel, noise_cov_g2: dict | None = None):
    """The best registered closed-form method (every one but ``model``; highest rank: rigid > dual >
    gravity) that applies to the model, built quietly with the given noise; None if none applies."""
    import warnings
    ranked = sorted(((rank, name) for name, (_, _, applies, rank) in METHODS.items()
                     if name != "model" and applies(model)
                     and not getattr(METHODS[name][0], "needs_gyro", False)), reverse=True)
    for _, name in ranked:
        factory = METHODS[name][0]
        opts = {"noise_cov_g2": noise_cov_g2}
        valid = method_options(factory)
        if valid is None or "warn_unobservable" in valid:
            opts["warn_unobservable"] = False
        if valid is None or "warn_geometry" in valid:
            opts["warn_geometry"] = False
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return factory(model, **opts)
        except (ValueError, AccmocapError):
            continue
    return None


def _model_with_monitor(model: BodyModel, **options):
    """``auto``'s model-based method: the filter with the best closed-form method beside it as a monitor
    (:func:`best_closed_form`, same noise), so that where the two disagree beyond their joint sd the
    output says so (``FLAG_DISAGREE``) and the filter restarts from the closed form if it persists."""
    from ..estimate import ModelBasedMethod
    from ..estimate.params import ModelParams
    params = ModelParams.from_options(options)
    monitor = best_closed_form(model, params.noise_cov_g2) if params.monitor_sigma > 0 else None
    return ModelBasedMethod(model, params=params, monitor=monitor)


def _register_builtin():
    from ..methods.gravity import GravityMethod
    from ..methods.imu import ImuMethod
    register_method("imu", ImuMethod, "gyroscope-aided inclination of every unit (needs <unit>_gx,_gy,_gz), then the "
                    "gravity chain solver; hinges about the vertical integrated from a given start "
                    "(vertical_start_deg), their sd growing with the gyroscope bias",
                    applies=lambda m: all(m.units_on(s) for s in m.segments), rank=30)
    register_method("gravity", GravityMethod, "readings treated as gravity only (seed eq. 10-11), with the motion and "
                    "mounting terms in its sd; the default for accelerometer-only recordings (docs/trust.md says why)",
                    applies=lambda m: all(m.units_on(s) for s in m.segments), rank=25)
    register_method("model", _model_with_monitor,
                    f"cubature Kalman filter over the whole chain (all units at once); models of up to "
                    f"{MODEL_MAX_DOF} DOF (its cost grows with the cube of the state: the 27-DOF fullbody runs a "
                    f"few times faster than real time after a start-up of about 1 s, a 3-DOF arm 200-600 times; with numba)",
                    applies=lambda m: bool(m.units) and m.ndof <= MODEL_MAX_DOF, rank=20)
    from .hybrid import HybridMethod
    register_method("hybrid", HybridMethod,
                    "the gravity method with the motion and mounting terms in its sd, and the model-based filter's "
                    "angles where the two agree and the filter explains the readings better (FLAG_DISAGREE where they "
                    "do not agree)",
                    applies=lambda m: all(m.units_on(s) for s in m.segments) and m.ndof <= MODEL_MAX_DOF, rank=5)
    from ..separate.method import SeparationMethod, rigid_applies, separation_applies
    register_method("dual", SeparationMethod, "dual-unit gravity/motion separation along the chain (seed eq. 29-51)", applies=separation_applies, rank=10)
    register_method("rigid", functools.partial(SeparationMethod, mode="rigid"), "rigid-body affine separation with every unit of a segment, f(p) = f0 + K p", applies=rigid_applies, rank=11)


_register_builtin()
from ..estimate.params import ModelParams as _ModelParams  # noqa: E402
_model_with_monitor.Params = _ModelParams       # the option names make_method checks
