"""Joint motions: functions of time giving angles, rates and accelerations (radians).

Every motion can be evaluated at any time, so the simulator can sample each unit at its own
instants (time offsets between units) and at any rate.  Derivatives are analytic for the
built-in motions and come from a smooth spline fit for tables, never from raw differences.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline, make_smoothing_spline

from ..errors import MotionError
from ..model.body import BodyModel

__all__ = ["Motion", "StaticMotion", "SinusoidMotion", "PiecewiseStaticMotion", "TableMotion",
           "BUILTIN_MOTIONS", "builtin_motion"]


class Motion:
    """Base class.  ``evaluate(t)`` returns ``(q, qd, qdd)``, each (N, ndof), SI (rad, rad/s, rad/s^2).

    ``root(t)`` returns ``(p_world_m, a_world_mps2)`` of a moving root, each (N, 3), or ``None``.
    ``default_duration_s`` is the natural length of the motion.
    """

    ndof: int
    default_duration_s: float = 10.0

    def evaluate(self, t_s: np.ndarray):  # pragma: no cover - interface
        raise NotImplementedError

    def root(self, t_s: np.ndarray):
        return None


@dataclass
class StaticMotion(Motion):
    """Hold one pose (radians) for ever."""

    pose_rad: np.ndarray
    default_duration_s: float = 10.0

    @property
    def ndof(self) -> int:
        return len(self.pose_rad)

    def evaluate(self, t_s):
        n = len(np.atleast_1d(t_s))
        q = np.tile(np.asarray(self.pose_rad, float), (n, 1))
        z = np.zeros_like(q)
        return q, z, z.copy()


@dataclass
class SinusoidMotion(Motion):
    """``q_i(t) = mean_i + amp_i sin(2 pi f_i t + phase_i)`` for each DOF (radians, Hz)."""

    mean_rad: np.ndarray
    amp_rad: np.ndarray
    freq_hz: np.ndarray
    phase_rad: np.ndarray
    default_duration_s: float = 10.0

    @property
    def ndof(self) -> int:
        return len(self.mean_rad)

    def evaluate(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float))[:, None]
        w = 2 * np.pi * np.asarray(self.freq_hz, float)
        ph = w * t + self.phase_rad
        q = self.mean_rad + self.amp_rad * np.sin(ph)
        qd = self.amp_rad * w * np.cos(ph)
        qdd = -self.amp_rad * w ** 2 * np.sin(ph)
        return q, qd, qdd


@dataclass
class PiecewiseStaticMotion(Motion):
    """A sequence of static poses (radians), each held for ``hold_s`` seconds (instant jumps).

    Only meant for static experiments: accelerations are zero everywhere, so readings are exact
    rest readings in every pose.
    """

    poses_rad: np.ndarray
    hold_s: float

    @property
    def ndof(self) -> int:
        return self.poses_rad.shape[1]

    @property
    def default_duration_s(self) -> float:
        return self.hold_s * len(self.poses_rad)

    def pose_index(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float))
        return np.clip((t // self.hold_s).astype(int), 0, len(self.poses_rad) - 1)

    def evaluate(self, t_s):
        q = self.poses_rad[self.pose_index(t_s)].astype(float)
        z = np.zeros_like(q)
        return q, z, z.copy()


@dataclass
class TableMotion(Motion):
    """A joint-angle table (e.g. an angles CSV, BVH or .mot), fitted by a smoothing cubic spline.

    Each DOF is fitted by :func:`scipy.interpolate.make_smoothing_spline` (``smoothing="cv"``), its
    penalty chosen by two-fold cross-validation on interleaved rows (fit the even rows for each
    penalty on a log grid, score on the odd rows; the full table then gets half the best penalty, as
    it has twice the rows per second).  So the noise of a real capture does not turn into huge
    accelerations: an interpolating spline differentiates twice what is in effect raw data (0.1 deg
    of noise at 200 Hz gives errors of ~10^3 rad/s^2 in ``qdd``; the smoothing spline ~1), while an
    exact table (noise-free but for the file's 6 decimals of a degree) gets the smallest penalty and
    is in effect interpolated.  ``smoothing="interpolate"`` is a plain cubic interpolating spline.
    Angles are unwrapped before fitting, so a table that crosses +-180 deg stays smooth.
    Outside the table's time span the first/last pose is held.
    """

    time_s: np.ndarray
    q_rad: np.ndarray
    smoothing: str = "cv"
    root_p_m: np.ndarray | None = None
    """Optional (N, 3) translation of the (single, free) root in the world, metres: ``root(t)`` then
    gives its spline and second derivative (a free root's ``<joint>_tx, _ty, _tz`` columns)."""
    _splines: list = field(init=False, repr=False)

    def __post_init__(self):
        t = np.asarray(self.time_s, float)
        q = np.unwrap(np.asarray(self.q_rad, float), axis=0)
        if len(t) < 5:
            raise MotionError(f"a motion table needs at least 5 rows to fit a spline, got {len(t)}")
        if np.any(np.diff(t) <= 0):
            raise MotionError("motion table time must increase strictly")
        if self.smoothing == "cv":
            if len(t) < 10:
                raise MotionError(f"a motion table needs at least 10 rows for a smoothing spline, got {len(t)}")
            fit = _smoothing_spline_cv
        elif self.smoothing == "interpolate":
            fit = CubicSpline
        else:
            raise MotionError(f"smoothing must be 'cv' or 'interpolate', got {self.smoothing!r}")
        self._splines = [fit(t, q[:, k]) for k in range(q.shape[1])]
        self._root_splines = None
        if self.root_p_m is not None:
            p = np.asarray(self.root_p_m, float)
            if p.shape != (len(t), 3) or not np.isfinite(p).all():
                raise MotionError(f"motion table root translation must be (N, 3) finite metres, got {p.shape}")
            self._root_splines = [fit(t, p[:, k]) for k in range(3)]
        self.time_s, self.q_rad = t, q

    def root(self, t_s):
        if self._root_splines is None:
            return None
        t = np.atleast_1d(np.asarray(t_s, float)) + self.time_s[0]
        inside = (t >= self.time_s[0]) & (t <= self.time_s[-1])
        tc = np.clip(t, self.time_s[0], self.time_s[-1])
        p = np.column_stack([s(tc) for s in self._root_splines])
        a = np.column_stack([s(tc, 2) for s in self._root_splines]) * inside[:, None]
        return p, a

    def _spline(self, t, nu=0):
        return np.column_stack([s(t, nu) for s in self._splines])

    @property
    def ndof(self) -> int:
        return self.q_rad.shape[1]

    @property
    def default_duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])

    def evaluate(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float)) + self.time_s[0]
        inside = (t >= self.time_s[0]) & (t <= self.time_s[-1])
        tc = np.clip(t, self.time_s[0], self.time_s[-1])
        q = self._spline(tc)
        qd = self._spline(tc, 1) * inside[:, None]
        qdd = self._spline(tc, 2) * inside[:, None]
        return q, qd, qdd


_CV_PENALTIES = 10.0 ** np.arange(-14.0, 2.01, 0.5)


def _smoothing_spline_cv(t: np.ndarray, y: np.ndarray):
    """Smoothing spline of y(t) with the penalty chosen by two-fold cross-validation (even/odd rows)."""
    ev, od = slice(0, None, 2), slice(1, None, 2)
    err = [np.mean((make_smoothing_spline(t[ev], y[ev], lam=lam)(t[od]) - y[od]) ** 2) for lam in _CV_PENALTIES]
    return make_smoothing_spline(t, y, lam=_CV_PENALTIES[int(np.argmin(err))] / 2)


def _deg(x):
    return np.radians(np.asarray(x, float))


def _swing(model: BodyModel) -> Motion:
    """Every DOF swings +-30 deg about 0 (moved inside its limits where needed), at 0.3-0.6 Hz."""
    lim = model.limits_rad()
    half = (lim[:, 1] - lim[:, 0]) / 2
    amp = np.minimum(_deg(30.0), 0.8 * half)
    mean = np.clip(0.0, lim[:, 0] + amp, lim[:, 1] - amp)   # centred on 0 where the limits allow
    freq = 0.3 + 0.3 * np.arange(model.ndof) / max(model.ndof - 1, 1)
    return SinusoidMotion(mean, amp, freq, np.linspace(0, np.pi / 2, model.ndof))


def _require(model: BodyModel, name: str, ndof: int | None = None, dofs: list[str] | None = None):
    if ndof is not None and model.ndof != ndof:
        raise MotionError(f"motion '{name}' is for a model with {ndof} DOF; model '{model.name}' has "
                          f"{model.ndof} ({', '.join(model.dof_names)}). Try the matching preset or motion 'swing'.")
    if dofs is not None and model.dof_names != dofs:
        raise MotionError(f"motion '{name}' needs DOFs {', '.join(dofs)}; model '{model.name}' has "
                          f"{', '.join(model.dof_names)}. Use the 'arm' preset or motion 'swing'.")


def _pendulum(model):
    _require(model, "pendulum", ndof=1)
    # seed Fig. 8: a pendulum swinging about +-45 deg at 0.7 Hz
    return SinusoidMotion(_deg([0.0]), _deg([45.0]), np.array([0.7]), np.array([0.0]))


def _table1(model):
    _require(model, "table1", ndof=2)
    # seed Table 1: static poses [0,0], [20,0], [50,0] deg, 10 s each by default
    return PiecewiseStaticMotion(_deg([[0, 0], [20, 0], [50, 0]]), hold_s=10.0)


def _arm_swing(model):
    _require(model, "arm-swing", dofs=["shoulder_1", "shoulder_2", "elbow_1"])
    # seed Fig. 12: the arm swung up and down, forearm about 0..180 deg relative to the upper arm.
    # shoulder flexion 0..80 deg and elbow 5..175 deg at 0.5 Hz, a little abduction at 0.25 Hz.
    # Written as mean + amp*sin(...): -cos(x) = sin(x - pi/2).
    return SinusoidMotion(mean_rad=_deg([40.0, 10.0, 90.0]), amp_rad=_deg([40.0, 10.0, 85.0]),
                          freq_hz=np.array([0.5, 0.25, 0.5]),
                          phase_rad=np.array([-np.pi / 2, 0.0, -np.pi / 2 - 0.3]), default_duration_s=10.0)


BUILTIN_MOTIONS = {
    "static": "hold the zero pose; 'static:A,B,..' holds a pose given in degrees, one value per DOF",
    "swing": "every DOF swings +-30 deg (within its limits) at 0.3-0.6 Hz",
    "pendulum": "seed Fig. 8: 1-DOF pendulum, 45 deg amplitude at 0.7 Hz (pendulum preset)",
    "table1": "seed Table 1: static poses [0,0], [20,0], [50,0] deg (link2dof preset)",
    "arm-swing": "seed Fig. 12: shoulder 0-80 deg, elbow 5-175 deg at 0.5 Hz (arm preset)",
}


def builtin_motion(spec: str, model: BodyModel) -> Motion:
    """A motion from a built-in name (see :data:`BUILTIN_MOTIONS`) or an angles CSV path.

    Human motion (``cmu:``/``opensense:``/``opensim:`` names, ``.bvh``/``.mot`` files) lives a layer
    above the simulator: :func:`accmocap.make_motion` resolves every kind of spec."""
    name, _, arg = str(spec).partition(":")
    if name == "static":
        if arg:
            pose = model.parse_pose_deg(arg, what=f"motion '{spec}'", example="static:20,0", error=MotionError)
            return StaticMotion(_deg(pose))
        return StaticMotion(np.zeros(model.ndof))
    builders = {"swing": _swing, "pendulum": _pendulum, "table1": _table1, "arm-swing": _arm_swing}
    if name in builders:
        return builders[name](model)
    from pathlib import Path
    p = Path(spec)
    if p.suffix.lower() == ".csv" or p.exists():
        from ..io.tables import read_angles_csv
        # columns by name in any order; a column that names a DOF the model lacks is an error
        table = read_angles_csv(p, model=model, strict=True)
        root_p = None
        tn = model.translation_names
        if tn and all(c in table.extra for c in tn):
            roots = [j for j in model.joints if j.parent == "world"]
            if len(roots) != 1 or not roots[0].free:
                raise MotionError(f"motion table '{spec}' has translation columns {', '.join(tn)}; a translated "
                                  "motion needs a model whose only root joint is free")
            root_p = np.column_stack([table.extra[c] for c in tn])
        return TableMotion(table.time_s, table.q_rad, root_p_m=root_p)
    raise MotionError(f"unknown motion '{spec}': use one of {', '.join(BUILTIN_MOTIONS)} or an angles CSV path")
