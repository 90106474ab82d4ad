"""Random mutations of valid input files, and one runner per parser, shared by the property tests
(tests/test_fuzz_parsers.py, a few hundred cases) and the long fuzz run (benchmarks/fuzz_parsers.py,
10,000 cases per parser).

Each runner takes the mutated bytes and a scratch folder, runs the parser, and checks the property:
either a clean :class:`accmocap.AccmocapError` (what the CLI prints as ``error:`` with exit 2) or a
valid result (checked for what "valid" means for that format).  Any other exception propagates: that
is a crash.
"""

from __future__ import annotations

import json
import random
import warnings
from pathlib import Path

import numpy as np

import accmocap as am
from accmocap.calibrate import load_calibrations
from accmocap.errors import AccmocapError
from accmocap.stream import format_line

_ROOT = Path(__file__).resolve().parents[1]

# pieces a hostile or unlucky file holds: separators, quotes, brackets, odd numbers and characters
TOKENS = [",", "\n", "\r\n", '"', "'", "[", "]", "{", "}", "=", "#", " ", "\t", "-", "+", ".", "e", "_", "0", "1", "9",
          "nan", "NaN", "inf", "-inf", "1e308", "1e400", "-1e308", "1e-320", "9" * 25, "2" * 20, "true", "false",
          "null", '""', "\uff11", "\u0661", "\x00", "\ufeff", "\u00e9", "\ud7ff", "time", "seq", "bad", "x", "ua_near",
          "units", "joints", "[[joints]]", "[[units]]", "{}", "[]", "0.5", "-0.0", "1_5", "0x10", "1e5"]


def mutate(data: bytes, rng: random.Random, max_ops: int = 4) -> bytes:
    """``data`` with 1 to ``max_ops`` random edits: delete, insert a token or raw byte, replace a
    number, duplicate / drop / swap lines, truncate."""
    b = bytearray(data)
    for _ in range(rng.randint(1, max_ops)):
        op = rng.randrange(9)
        n = len(b)
        i = rng.randrange(n + 1) if n else 0
        if op == 0 and n:                                          # delete a short range
            del b[i:i + rng.randint(1, 8)]
        elif op == 1:                                              # insert a token
            b[i:i] = rng.choice(TOKENS).encode("utf-8", "surrogatepass")
        elif op == 2:                                              # insert raw bytes
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
        elif op == 3 and n:                                        # replace a number-like run
            j = i
            while j < n and chr(b[j]) in "0123456789.-+e":
                j += 1
            b[i:j] = rng.choice(TOKENS[19:]).encode("utf-8", "surrogatepass")
        elif op in (4, 5, 6):                                      # line-level edits
            lines = bytes(b).split(b"\n")
            if len(lines) > 1:
                k = rng.randrange(len(lines))
                if op == 4:
                    lines.insert(k, lines[rng.randrange(len(lines))])
                elif op == 5:
                    del lines[k]
                else:
                    m = rng.randrange(len(lines))
                    lines[k], lines[m] = lines[m], lines[k]
            b = bytearray(b"\n".join(lines))
        elif op == 7 and n:                                        # truncate
            del b[i:]
        elif op == 8 and n:                                        # flip a byte
            b[rng.randrange(n)] ^= 1 << rng.randrange(8)
    return bytes(b)


# ---------------------------------------------------------------------------- valid seeds
def _arm():
    return am.load_model("arm")


def seed_files() -> dict[str, bytes]:
    """One valid file per parser (small, so that a mutation often hits something that matters)."""
    from accmocap.io.tables import write_angles_csv, write_recording_csv
    import tempfile
    m = _arm()
    sim = am.simulate(m, am.make_motion("arm-swing", m), duration_s=0.1, rate_hz=50.0, errors=am.IDEAL, seed=0)
    out = {"model_toml": (_ROOT / "src/accmocap/presets/arm.toml").read_bytes()}
    with tempfile.TemporaryDirectory() as d:
        write_recording_csv(Path(d) / "r.csv", sim.recording)
        out["recording_csv"] = (Path(d) / "r.csv").read_bytes()
        write_angles_csv(Path(d) / "a.csv", sim.truth)
        out["angles_csv"] = (Path(d) / "a.csv").read_bytes()
        try:
            from accmocap.export import write_angles_parquet
            write_angles_parquet(Path(d) / "a.parquet", sim.truth, model_name="arm")
            out["parquet"] = (Path(d) / "a.parquet").read_bytes()
        except AccmocapError:      # no pyarrow (the core-only CI job)
            pass
    cal = {"format": "accmocap-calibration", "version": 1, "method": "multi-position", "model": "arm", "source": {},
           "units": {"ua_near": {"K": np.eye(3).tolist(), "bias_g": [0.01, 0.0, -0.02], "range_g": 8.0,
                                 "noise_cov_g2": (np.eye(3) * 2.5e-5).tolist(), "method": "multi-position",
                                 "date_utc": "2026-01-01T00:00:00Z", "residuals": {"rms_mg": 1.0},
                                 "std_errors": {"bias_mg": [0.1, 0.1, 0.1]}, "warnings": ["w"]},
                     "ua_far": {"R_attach": np.eye(3).tolist()}}}
    out["calibration_json"] = json.dumps(cal, indent=1).encode()
    f = sim.recording.f_g.reshape(len(sim.recording), -1)
    lines = ["seq,time," + ",".join(m.recording_columns[1:])]
    lines += [format_line(t, v, seq=i) for i, (t, v) in enumerate(zip(sim.recording.time_s, f))]
    out["stream_lines"] = ("\n".join(lines) + "\n").encode()
    return out


# ---------------------------------------------------------------------------- runners
def _write(tmp: Path, name: str, data: bytes) -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


def run_model_toml(data: bytes, tmp: Path):
    p = _write(tmp, "m.toml", data)
    try:
        m = am.load_model(p)
    except AccmocapError:
        return "error"
    # valid: names make distinct columns, numbers finite, and the model round-trips through TOML
    again = am.model_from_toml(m.to_toml())
    assert again.dof_names == m.dof_names and again.unit_names == m.unit_names
    assert all(np.isfinite(j.origin_m).all() for j in m.joints) and all(np.isfinite(u.position_m).all() for u in m.units)
    return "ok"


def run_recording_csv(data: bytes, tmp: Path):
    p = _write(tmp, "r.csv", data)
    m = _arm()
    try:
        rec = am.read_recording_csv(p, m)
    except AccmocapError:
        return "error"
    assert np.isfinite(rec.time_s).all() and (np.diff(rec.time_s) > 0).all() and np.isfinite(rec.f_g).all()
    from accmocap.io.blocks import iter_recording_blocks
    blocks = list(iter_recording_blocks(p, m, block_rows=2))     # the block reader agrees with the whole read
    assert np.array_equal(np.concatenate([b.time_s for b in blocks]), rec.time_s)
    return "ok"


def run_calibration_json(data: bytes, tmp: Path):
    p = _write(tmp, "c.json", data)
    try:
        cal = load_calibrations([p], _arm())
    except AccmocapError:
        return "error"
    f = cal.apply_intrinsics(np.tile([0.0, 1.0, 0.0], (3, 4, 1)), _arm().unit_names)
    assert np.isfinite(f).all()
    cal.apply_mounting(_arm())
    return "ok"


def run_stream_lines(data: bytes, tmp: Path):
    from accmocap.stream import LineSource, StreamRunner
    m = _arm()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)   # accmocap's own warnings; a RuntimeWarning stays
        pipe = am.CapturePipeline(m, method="gravity")
    src = LineSource(m, data.split(b"\n"), name="fuzz", batch=7)
    try:
        s = StreamRunner(pipe, src).run()
    except AccmocapError:      # e.g. readings plainly not in g (the units check on the first chunk)
        return "error"
    assert s.frames_in == s.frames_out + sum(s.dropped.values()) + s.unprocessed
    assert s.missed >= 0 and s.source_counts["malformed"] >= 0
    return "ok"


def run_angles_csv(data: bytes, tmp: Path):
    from accmocap.export import export_angles, read_angles
    p = _write(tmp, "a.csv", data)
    m = _arm()
    try:
        table = read_angles(p, m)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)   # accmocap's own warnings; a RuntimeWarning stays
            export_angles(table, m, "bvh", tmp / "x.bvh")
    except AccmocapError:
        return "error"
    assert np.isfinite(table.time_s).all() and not np.isinf(table.q_rad).any()
    assert "nan" not in (tmp / "x.bvh").read_text().lower().split("motion")[-1]
    return "ok"


def run_parquet(data: bytes, tmp: Path):
    from accmocap.export import read_angles
    p = _write(tmp, "a.parquet", data)
    try:
        table = read_angles(p, _arm())
    except AccmocapError:
        return "error"
    assert np.isfinite(table.time_s).all() and len(table.dof_names) == _arm().ndof
    return "ok"


RUNNERS = {"model_toml": run_model_toml, "recording_csv": run_recording_csv, "calibration_json": run_calibration_json,
           "stream_lines": run_stream_lines, "angles_csv": run_angles_csv, "parquet": run_parquet}
