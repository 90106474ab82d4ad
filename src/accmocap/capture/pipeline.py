"""The capture pipeline: recording -> joint angles, one code path for batch and streaming.

A :class:`CapturePipeline` holds no per-run data.  ``init_state()`` gives the state before the
first frame; ``step(state, chunk)`` processes a chunk of N frames (vectorised over N) and returns
its angles and the next state.  Batch is a few big chunks (:func:`capture`, :data:`BLOCK_FRAMES` each);
streaming is many small ones.  Splitting a run anywhere, with the state carried over, gives the same output.

Before the method runs, each sample of each unit gets a status (``STATUS_*``): missing (NaN),
saturated (an axis at the unit's range), implausible (a norm beyond :data:`PLAUSIBLE_G`) or flagged
bad by the source.  Units with a non-zero
status are left out of that sample, and the output says so per sample (``<unit>_status``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from ..errors import AccmocapError
from ..flags import (STATUS_FLAGGED, STATUS_IMPLAUSIBLE, STATUS_MISSING, STATUS_OK,  # noqa: F401 (re-exported)
                     STATUS_SATURATED)
from ..flags import Flag, FlagCounter, Status
from ..io.tables import AnglesTable, Recording
from ..model.body import BodyModel
from .methods import make_method

__all__ = ["CapturePipeline", "CaptureResult", "capture", "SD_MAX_RAD", "STATUS_OK", "STATUS_SATURATED",
           "STATUS_MISSING", "STATUS_FLAGGED", "STATUS_IMPLAUSIBLE", "PLAUSIBLE_G"]

BLOCK_FRAMES = 16_384
"""Frames per internal step of :meth:`CapturePipeline.run` when no chunk size is given: the method's
temporaries then stay in the CPU cache (about 1.5-2x faster than one step over a long recording;
``benchmarks/bench_methods.py``).  Any split gives the same output, so this changes no number."""

SD_MAX_RAD = float(np.pi / np.sqrt(3.0))
"""Largest standard deviation reported (104 deg, that of an angle uniform on the circle): an sd at this
cap means the angle is not determined at all (e.g. at a singular pose)."""

PLAUSIBLE_G = 20.0
"""Largest reading (norm, g) taken as possible on a body segment: limb accelerations in sport stay
below about 10-15 g apart from impacts (a heel strike's shank spike is brief and filtered by the unit
itself).  A reading beyond it is marked ``STATUS_IMPLAUSIBLE`` and left out, as a saturated one is;
``CapturePipeline(plausible_g=...)`` changes it (``inf``: off)."""


@dataclass
class CaptureResult:
    """angles: the output table; summary: counts (frames in/out, exclusions, flags)."""

    angles: AnglesTable
    summary: dict = field(default_factory=dict)


class CapturePipeline:
    """Calibration -> unit status -> method, for one model.

    Parameters
    ----------
    model : the body model (units as nominally mounted).
    method : a method name (``accmocap.capture.METHODS``) or a method object.
    calibration : optional object with ``apply_intrinsics(f_g (N,K,3), unit_names) -> f_g`` and
        ``apply_mounting(model) -> model`` (see ``accmocap.calibrate``); applied before the method.
    range_g : per-unit measurement range in g (float or dict name -> float) for saturation; a
        reading within 0.1 % of it counts as saturated.  ``None``: no saturation check.
    plausible_g : a reading whose norm exceeds this (g) is marked ``STATUS_IMPLAUSIBLE`` and left out
        (:data:`PLAUSIBLE_G`, 20 g; ``inf``: off).
    method_options : passed to the method's constructor.  ``noise_cov_g2`` (unit name -> (3, 3) g^2,
        see ``accmocap.fuse``) fixes the units' noise; otherwise it comes from the calibration
        (``calibration.noise_cov_g2(unit_names)``, if offered), or :meth:`run` estimates it from the
        recording's static stretches; :meth:`step` alone (streaming) uses the method's default.  The
        summary's ``noise["cov_g2"]`` is the covariance :meth:`run` used: pass it as ``noise_cov_g2``
        to a streaming pipeline for the same output (``accmocap.capture.options``).
    smooth : :meth:`run` uses the method's offline smoother (``ModelBasedMethod.smooth``, the imu
        method's forward-backward ``ImuMethod.smooth``) over the
        whole recording instead of the causal filter; :meth:`step` then refuses (not causal).
    """

    def __init__(self, model: BodyModel, method="auto", calibration=None, range_g=None, plausible_g: float = PLAUSIBLE_G,
                 smooth: bool = False,
                 **method_options):
        self.calibration = calibration
        self.smooth = bool(smooth)
        self.nominal_model = model
        self.model = calibration.apply_mounting(model) if calibration is not None else model
        self.noise_cov_g2, self.noise_source = method_options.get("noise_cov_g2"), "given"
        if self.noise_cov_g2 is None and calibration is not None and hasattr(calibration, "noise_cov_g2"):
            self.noise_cov_g2, self.noise_source = calibration.noise_cov_g2(model.unit_names), "calibration"
            if self.noise_cov_g2 is not None:
                method_options = dict(method_options, noise_cov_g2=self.noise_cov_g2)
        if self.noise_cov_g2 is None:
            self.noise_source = None
        self._method_spec = (method, method_options)
        self.method = make_method(method, self.model, **method_options) if isinstance(method, str) else method
        if self.smooth and method != "auto":
            self._check_smoother()
        # the output's column names, once (a streaming step is often one frame)
        self._flag_cols = [f"{j.name}_flags" for j in self.model.joints]
        self._status_cols = [f"{u}_status" for u in self.model.unit_names]
        self._dof_names = self.model.dof_names
        k = len(model.units)
        if range_g is None and calibration is not None and hasattr(calibration, "range_g"):
            range_g = calibration.range_g(model.unit_names)
        if range_g is None:
            self.range_g = np.full(k, np.inf)
        elif isinstance(range_g, dict):
            self.range_g = np.array([float(range_g.get(n, np.inf)) for n in model.unit_names])
        else:
            self.range_g = np.full(k, float(range_g))
        if not float(plausible_g) > 0:
            raise AccmocapError(f"plausible_g must be a positive number of g (inf: no check), got {plausible_g!r}")
        self.plausible_g = float(plausible_g)

    # ------------------------------------------------------------------ one code path
    def init_state(self) -> dict:
        return {"method": self.method.init_state(), "frames": 0, "last_time": -np.inf}

    def unit_status(self, f_g: np.ndarray, bad: np.ndarray | None = None) -> np.ndarray:
        """(N, K) status bits for raw readings (N, K, 3) and an optional (N, K) bad mask."""
        f = np.asarray(f_g)
        with np.errstate(invalid="ignore"):
            saturated = (np.abs(f) >= 0.999 * self.range_g[:, None]).any(axis=2)   # (an infinite axis too)
        status = np.where(np.isnan(f).any(axis=2), STATUS_MISSING, 0) | np.where(saturated, STATUS_SATURATED, 0)
        if np.isfinite(self.plausible_g):
            with np.errstate(invalid="ignore", over="ignore"):     # NaN compares False; 1e300 squared is inf
                far = (f ** 2).sum(axis=2) > self.plausible_g ** 2
            status |= np.where(far, STATUS_IMPLAUSIBLE, 0)
        if bad is not None:
            status |= np.where(bad, STATUS_FLAGGED, 0)
        return status

    def step(self, state: dict, chunk: Recording, bad: np.ndarray | None = None):
        """Process one chunk; return ``(AnglesTable, next_state)``.  ``state`` is not modified.
        Calibrated time offsets are not applied here (only :meth:`run` moves units onto the
        reference clock): a warning says so once."""
        self._check_streamable(chunk)
        return self._step(state, chunk, bad, None)

    def step_into(self, state: dict, chunk: Recording, into, bad: np.ndarray | None = None, extra=()) -> dict:
        """As :meth:`step`, but the chunk's rows are appended to ``into`` (an
        :class:`~accmocap.io.tables.AnglesBuffer` with room for them) instead of returned as a table;
        returns the next state.  ``extra``: more column groups ``(names, values (N, len(names)), dtype)``
        for the same rows, after the pipeline's own (the stream runner's ``stream_*`` columns).  The
        rows are those :meth:`step` returns, to the last bit (``tests/test_stream_speed.py``)."""
        self._check_streamable(chunk)
        return self._step(state, chunk, bad, None, into, extra)

    def _check_streamable(self, chunk: Recording) -> None:
        if self.smooth:
            raise AccmocapError("the offline smoother (smooth=True) needs the whole recording: use "
                                "CapturePipeline.run (batch capture), not step (streaming)", option="smooth")
        if not getattr(self, "_offsets_warned", False):
            get = getattr(self.calibration, "time_offsets_s", None)
            if get is not None and get(chunk.unit_names):
                import warnings
                from ..errors import AccmocapWarning
                warnings.warn("the calibration gives time offsets (time_offset_s); chunk-by-chunk capture "
                              "(stream) does not apply them, only batch capture does", AccmocapWarning, stacklevel=3)
            self._offsets_warned = True

    def _smooth_run(self, recording: Recording, status: np.ndarray) -> AnglesTable:
        """The whole recording through the method's offline smoother (same columns as a step)."""
        t, f = recording.time_s, recording.f_g
        if self.calibration is not None:
            f = self.calibration.apply_intrinsics(f, recording.unit_names)
        om = recording.omega_radps
        if om is not None and getattr(self.method, "uses_gyro", False):
            # a method that takes gyroscopes (imu) gets the calibrated angular velocities, as in a step
            if self.calibration is not None and hasattr(self.calibration, "apply_gyro"):
                om = self.calibration.apply_gyro(om, f, recording.unit_names)
            out = self.method.smooth(t, f, status == 0, omega_radps=om)
        else:
            out = self.method.smooth(t, f, status == 0)
        extra = self._translation_columns(out, len(t))
        extra.update({c: out.joint_flags[:, i] for i, c in enumerate(self._flag_cols)})
        extra.update({c: status[:, k] for k, c in enumerate(self._status_cols)})
        sd = None if out.sd_rad is None else np.minimum(out.sd_rad, SD_MAX_RAD)
        return AnglesTable(t.copy(), out.q_rad, list(self._dof_names), sd, extra)

    def _translation_columns(self, out, n: int) -> dict:
        """A free root's translation columns ``<joint>_tx, _ty, _tz`` (metres, world frame): NaN unless
        the method estimates it (gravity never shows it; docs/conventions.md); where it does (the
        model-based filter, ``docs/model-based.md``), followed by ``<joint>_tx_sd, _ty_sd, _tz_sd``
        (metres)."""
        names = self.model.translation_names
        if not names:
            return {}
        tr = getattr(out, "translation_m", None)
        if tr is None:
            return {c: np.full(n, np.nan) for c in names}
        cols = {c: tr[:, i] for i, c in enumerate(names)}
        sd = getattr(out, "translation_sd_m", None)
        if sd is not None:
            cols.update({f"{c}_sd": sd[:, i] for i, c in enumerate(names)})
        return cols

    def _step(self, state: dict, chunk: Recording, bad, status, into=None, extra=()):
        t = chunk.time_s
        if len(t) and t[0] <= state["last_time"]:
            raise AccmocapError(f"chunk starts at t={t[0]} s, not after the previous chunk's last time "
                                f"{state['last_time']} s")
        f = chunk.f_g
        if status is None:
            status = self.unit_status(f, bad)
        if self.calibration is not None:
            f = self.calibration.apply_intrinsics(f, chunk.unit_names)
        omega = chunk.omega_radps
        if omega is not None and self.calibration is not None and hasattr(self.calibration, "apply_gyro"):
            omega = self.calibration.apply_gyro(omega, f, chunk.unit_names)
        valid = status == 0
        # a method that declares it never changes the state it is given needs no defensive copy
        mstate_in = state["method"] if getattr(self.method, "state_read_only", False) else copy.deepcopy(state["method"])
        if omega is not None and getattr(self.method, "uses_gyro", False):
            # a method that takes gyroscopes gets the calibrated angular velocities (N, K, 3) rad/s,
            # NaN for units without a gyroscope
            out, mstate = self.method.step(mstate_in, t, f, valid, omega_radps=omega)
        else:
            out, mstate = self.method.step(mstate_in, t, f, valid)
        new_state = {"method": mstate, "frames": state["frames"] + len(t),
                     "last_time": float(t[-1]) if len(t) else state["last_time"]}
        if into is not None:
            # streaming: the rows go straight into the runner's preallocated buffer, with the columns in
            # groups (one block copy each), not one array per column in a dict
            into.append(t, out.q_rad, out.sd_rad, self._column_groups(out, status) + tuple(extra),
                        sd_max=SD_MAX_RAD, dof_names=self._dof_names)
            return new_state
        flags = out.joint_flags
        extra = self._translation_columns(out, len(t))
        extra.update({c: flags[:, i] for i, c in enumerate(self._flag_cols)})
        extra.update({c: status[:, k] for k, c in enumerate(self._status_cols)})
        sd = None if out.sd_rad is None else np.minimum(out.sd_rad, SD_MAX_RAD)   # NaN stays NaN
        table = AnglesTable(t.copy(), out.q_rad, list(self._dof_names), sd, extra)
        return table, new_state

    def _column_groups(self, out, status) -> tuple:
        """The extra columns of :meth:`_step`'s table as groups ``(names, values, dtype)`` for an
        ``AnglesBuffer``, in the table's order: a free root's translation (NaN unless the method gives
        it) and its sd, the joints' flags, the units' status."""
        names = getattr(self, "_group_names", None)
        if names is None:
            tr = tuple(self.model.translation_names)
            names = self._group_names = (tr, tuple(f"{c}_sd" for c in tr), tuple(self._flag_cols),
                                         tuple(self._status_cols))
        tr, tr_sd, fl, st = names
        groups = ()
        if tr:
            t_m = getattr(out, "translation_m", None)
            groups = ((tr, np.nan if t_m is None else t_m, float),)
            sd = None if t_m is None else getattr(out, "translation_sd_m", None)
            if sd is not None:
                groups += ((tr_sd, sd, float),)
        return groups + ((fl, out.joint_flags, np.int64), (st, status, np.int64))

    def _check_smoother(self) -> None:
        if not callable(getattr(self.method, "smooth", None)):
            from .methods import MethodError
            raise MethodError(f"method '{self.method.name}' has no offline smoother (smooth=True); "
                              "only the methods with the model-based filter ('model', 'hybrid') and 'imu' have one",
                              option="smooth")

    def save_state(self, state: dict, path) -> None:
        """Write a state from :meth:`step` to a file (see ``accmocap.io.state``)."""
        from ..io.state import save_state
        save_state(self, state, path)

    def load_state(self, path) -> dict:
        """Read a state saved by :meth:`save_state`; refuses one saved for another model or method."""
        from ..io.state import load_state
        return load_state(self, path)

    def run(self, recording: Recording, chunk_size: int | None = None, progress=None) -> CaptureResult:
        """Batch: the whole recording, in steps of ``chunk_size`` frames (default :data:`BLOCK_FRAMES`;
        the output does not depend on it).  ``progress(frames_done_in_this_step)`` after each step."""
        recording.check_against(self.nominal_model)
        recording = self._time_aligned(recording)
        status = self.unit_status(recording.f_g)
        pipeline, noise = self._for_recording(recording)._with_noise_estimate(recording, status)
        n = len(recording)
        if self.smooth:
            angles = pipeline._smooth_run(recording, status)
            if progress is not None:
                progress(n)
            summary = summarise(angles, self.model, frames_in=n)
            summary["noise"] = noise
            return CaptureResult(angles, summary)
        state = pipeline.init_state()
        size = BLOCK_FRAMES if not chunk_size else int(chunk_size)
        tables = []
        for start in range(0, n, max(size, 1)):
            tab, state = pipeline._step(state, recording.slice(start, start + size), None,
                                        status[start:start + size])
            tables.append(tab)
            if progress is not None:
                progress(len(tab))
        angles = concat_tables(tables)
        summary = summarise(angles, self.model, frames_in=n)
        summary["noise"] = noise
        resets = state["method"].get("restarts") if isinstance(state.get("method"), dict) else None
        if resets is not None:
            summary["resets"] = int(resets)     # the model-based filter's restarts (start-up not counted)
        return CaptureResult(angles, summary)

    def _for_recording(self, recording: Recording) -> "CapturePipeline":
        """Self, or for ``method="auto"`` on a recording where every unit has a gyroscope, a copy
        with the method ``auto`` picks for it (``default_method(model, has_gyro)``); with
        ``smooth=True``, the method that will run must have a smoother."""
        pipeline = self._resolved_for(recording)
        if pipeline.smooth:
            pipeline._check_smoother()
        return pipeline

    def _resolved_for(self, recording: Recording) -> "CapturePipeline":
        method, options = self._method_spec
        if method != "auto" or recording.has_gyro is None or not bool(np.all(recording.has_gyro)):
            return self
        from .methods import default_method
        name = default_method(self.model, recording.has_gyro)
        if name == default_method(self.model):
            return self
        other = copy.copy(self)
        other._method_spec = (name, options)
        other.method = make_method(name, self.model, **options)
        return other

    def _time_aligned(self, recording: Recording) -> Recording:
        """The recording with each unit moved onto the reference clock by its calibrated
        ``time_offset_s`` (linear interpolation; batch only: ``stream`` does not apply them)."""
        get = getattr(self.calibration, "time_offsets_s", None)
        offsets = get(recording.unit_names) if get is not None else None
        if not offsets:
            return recording
        from ..calibrate.gyro import apply_time_offset
        f = recording.f_g.copy()
        om = None if recording.omega_radps is None else recording.omega_radps.copy()
        for k, name in enumerate(recording.unit_names):
            d = offsets.get(name)
            if d:
                f[:, k] = apply_time_offset(recording.time_s, f[:, k], d)
                if om is not None and recording.has_gyro[k]:
                    om[:, k] = apply_time_offset(recording.time_s, om[:, k], d)
        return Recording(recording.time_s, f, list(recording.unit_names), om, recording.has_gyro.copy())

    def _with_noise_estimate(self, recording: Recording, status: np.ndarray | None = None):
        """``(pipeline, noise summary)``: self when the noise is fixed, else a copy whose method uses
        the noise covariance estimated from the recording's static stretches (``accmocap.fuse``)."""
        from ..fuse.noise import NoiseEstimate, estimate_noise_cov
        names = self.model.unit_names
        if self.noise_source is not None:
            given = {u: np.asarray(self.noise_cov_g2[u], float) for u in names if u in self.noise_cov_g2}
            est = NoiseEstimate(given, {}, {u: self.noise_source for u in given})
            return self, dict(est.summary(), cov_g2={u: Q.tolist() for u, Q in given.items()})
        method, options = self._method_spec
        if not isinstance(method, str):
            return self, {"source": "set by the method object", "units": {}, "notes": []}
        f = recording.f_g
        valid = (self.unit_status(f) if status is None else status) == 0
        if self.calibration is not None:
            f = self.calibration.apply_intrinsics(f, recording.unit_names)
        # samples left out (missing, saturated, implausible such as 1e300) reach the estimator as NaN:
        # they are not still, and a 1e300 squared does not overflow in its sums
        f = np.where(valid[..., None], f, np.nan)
        est = estimate_noise_cov(recording.time_s, f, names, valid)
        other = copy.copy(self)
        other.noise_cov_g2, other.noise_source = est.cov_g2, "static"
        other.method = make_method(method, self.model, **dict(options, noise_cov_g2=est.cov_g2))
        return other, dict(est.summary(), cov_g2={u: np.asarray(Q).tolist() for u, Q in est.cov_g2.items()})


def concat_tables(tables: list[AnglesTable]) -> AnglesTable:
    if len(tables) == 1:
        return tables[0]
    first = tables[0]
    sd = None if first.sd_rad is None else np.concatenate([t.sd_rad for t in tables])
    return AnglesTable(np.concatenate([t.time_s for t in tables]), np.concatenate([t.q_rad for t in tables]),
                       first.dof_names, sd, {k: np.concatenate([t.extra[k] for t in tables]) for k in first.extra})


def summary_counter(model: BodyModel) -> FlagCounter:
    """The counter of a model's ``<unit>_status`` and ``<joint>_flags`` columns."""
    return FlagCounter({**{f"{u}_status": Status for u in model.unit_names},
                        **{f"{j.name}_flags": Flag for j in model.joints}})


def counts_summary(counter: FlagCounter, model: BodyModel, frames_in: int, frames_out: int) -> dict:
    """The capture summary from a :func:`summary_counter`: frames, unit exclusions by reason, joint flags
    by kind (columns a table did not have are left out)."""
    counts = counter.counts()
    seen = counter.seen
    units = {u: counts[f"{u}_status"] for u in model.unit_names if f"{u}_status" in seen}
    joints = {j.name: counts[f"{j.name}_flags"] for j in model.joints if f"{j.name}_flags" in seen}
    return {"frames_in": int(frames_in), "frames_out": int(frames_out), "units_excluded": units,
            "joint_flags": joints}


def summarise(angles: AnglesTable, model: BodyModel, frames_in: int) -> dict:
    """Counts of frames, unit exclusions by reason, and joint flags by kind."""
    counter = summary_counter(model)
    counter.add(angles.extra)
    return counts_summary(counter, model, frames_in, len(angles))


def capture(model: BodyModel, recording: Recording, method="auto", calibration=None, **options) -> CaptureResult:
    """Joint angles for a whole recording (batch).  See :class:`CapturePipeline`."""
    return CapturePipeline(model, method=method, calibration=calibration, **options).run(recording)
