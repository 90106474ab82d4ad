"""Registry of capture methods.  Each method has ``name``, ``init_state()`` and
``step(state, time_s, f_g, valid) -> (MethodOutput, state)``; see ``accmocap.methods.gravity``.
A method whose ``step`` never changes the state it is given may say so with the class attribute
``state_read_only = True``: the pipeline then passes the state without a defensive copy (it copies
otherwise; ``tests/test_stream.py`` checks that no registered method changes its input state)."""

from __future__ import annotations

from typing import Callable

from ..errors import AccmocapError
from ..errors import MethodError  # noqa: F401 (defined in errors.py, importable here too)
from ..model.body import BodyModel

__all__ = ["METHODS", "register_method", "make_method", "default_method"]

METHODS: dict[str, tuple] = {}  # name -> (factory, description, applies, rank)

MODEL_MAX_DOF = 12
"""Largest model (DOF) the model-based estimator takes: on the 27-DOF fullbody preset it runs at about
16 frames/s and does not converge, where the closed-form chain methods work (measured 2026-12-13)."""


def register_method(name: str, factory: Callable, description: str, applies=None, rank: int = 0) -> None:
    """Add a method.  ``applies(model) -> bool`` says whether it can run on a model; among those that
    apply, ``auto`` picks the highest ``rank``."""
    METHODS[name] = (factory, description, applies or (lambda m: True), rank)


def default_method(model: BodyModel) -> str:
    """The best registered method the model's units allow."""
    ok = [(rank, name) for name, (_, _, applies, rank) in METHODS.items() if applies(model)]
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
    try:
        return factory(model, **options)
    except TypeError as exc:
        if "unexpected keyword argument" in str(exc):
            bad = str(exc).split("argument")[-1].strip(" '")
            raise MethodError(f"method '{name}' has no option '{bad}'") from None
        raise


def _register_builtin():
    from ..methods.gravity import GravityMethod
    register_method("gravity", GravityMethod, "readings treated as gravity only (seed eq. 10-11)",
                    applies=lambda m: all(m.units_on(s) for s in m.segments), rank=0)
    from ..estimate import ModelBasedMethod
    register_method("model", ModelBasedMethod,
                    f"cubature Kalman filter over the whole chain (all units at once); models of up to "
                    f"{MODEL_MAX_DOF} DOF (its cost grows with the cube of the state)",
                    applies=lambda m: bool(m.units) and m.ndof <= MODEL_MAX_DOF, rank=20)
    from ..separate.method import SeparationMethod, rigid_applies, separation_applies
    register_method("dual", SeparationMethod, "dual-unit gravity/motion separation along the chain (seed eq. 29-51)", applies=separation_applies, rank=10)
    register_method("rigid", lambda m, **o: SeparationMethod(m, mode="rigid", **o), "rigid-body affine separation with every unit of a segment, f(p) = f0 + K p", applies=rigid_applies, rank=11)


_register_builtin()
