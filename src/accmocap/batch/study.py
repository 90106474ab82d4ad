"""Synthetic studies: N simulated recordings with truth, and a manifest, for measuring a pipeline.

Recording ``i`` uses motion ``motions[i % len(motions)]`` and its own random stream
``numpy.random.SeedSequence([seed, i])``, which draws (a) the variation of the motion and (b) the
seed of the simulator's sensor errors and noise.  A sinusoidal motion (``swing``, ``pendulum``,
``arm-swing``) is varied per recording: every DOF's amplitude times U(0.6, 1), frequency times
U(0.8, 1.25), phase plus U(0, 2 pi); its mean is kept, so the motion stays inside the joint limits.
Static and table motions are used as they are.  The same arguments give the same files.
"""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np

from .engine import BatchError
from ..io.files import replacing
from ..model.load import PRESETS, load_model
from ..simulate import REALISTIC, ErrorModel, SinusoidMotion, simulate
from ..motions import make_motion

__all__ = ["simulate_study", "vary_motion"]


def vary_motion(motion, rng: np.random.Generator):
    """``(motion, description)``: a varied copy of a sinusoidal motion (see the module docstring)."""
    if not isinstance(motion, SinusoidMotion):
        return motion, {"amp_scale": "", "freq_scale": ""}
    d = motion.ndof
    amp = rng.uniform(0.6, 1.0, d)
    freq = rng.uniform(0.8, 1.25, d)
    phase = rng.uniform(0.0, 2 * np.pi, d)
    varied = replace(motion, amp_rad=np.asarray(motion.amp_rad) * amp, freq_hz=np.asarray(motion.freq_hz) * freq,
                     phase_rad=np.asarray(motion.phase_rad) + phase)
    fmt = lambda a: ";".join(f"{x:.4f}" for x in a)  # noqa: E731
    return varied, {"amp_scale": fmt(amp), "freq_scale": fmt(freq)}


def simulate_study(model: str, n: int, out_dir: str | Path, *, motions=("swing",), duration_s: float | None = None,
                   rate_hz: float = 100.0, seed: int = 0, errors: ErrorModel = REALISTIC,
                   progress=None) -> Path:
    """Write ``OUT/rec_XXXX/{recording,truth}.csv, errors.json`` for ``n`` recordings and ``OUT/manifest.csv``.

    Parameters
    ----------
    model : preset name or TOML path (written to the manifest as given for a preset, else absolute).
    motions : built-in motion names or angles CSVs, used in turn.
    duration_s, rate_hz : length (default: the motion's own) and sampling rate of each recording.
    errors : sensor error sizes; each recording draws its own errors from them.
    progress : optional callable, called with 1 after each recording.

    Returns the manifest path.  Its columns: ``recording, truth, model, name, motion, seed,
    amp_scale, freq_scale`` (``batch`` uses the first four and carries the rest into its summary).
    """
    if n < 1:
        raise BatchError(f"n must be at least 1, got {n}", option="n")
    if not motions:
        raise BatchError("give at least one motion")
    m = load_model(model)
    base = {spec: make_motion(spec, m) for spec in motions}   # validates every motion before writing
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    width = max(4, len(str(n - 1)))
    model_cell = model if str(model) in PRESETS else str(Path(model).resolve())
    rows = []
    for i in range(n):
        spec = motions[i % len(motions)]
        ss = np.random.SeedSequence([int(seed), i])
        motion_ss, sim_ss = ss.spawn(2)
        motion_rng = np.random.default_rng(motion_ss)
        sim_seed = int(sim_ss.generate_state(1)[0])
        motion, desc = vary_motion(base[spec], motion_rng)
        sim = simulate(m, motion, duration_s=duration_s, rate_hz=rate_hz, errors=errors, seed=sim_seed)
        name = f"rec_{i:0{width}d}"
        sim.write(out / name)
        rows.append({"recording": f"{name}/recording.csv", "truth": f"{name}/truth.csv", "model": model_cell,
                     "name": name, "motion": spec, "seed": sim_seed, **desc})
        if progress is not None:
            progress(1)
    path = out / "manifest.csv"
    with replacing(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return path
