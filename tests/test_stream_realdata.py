"""Streaming on real data nobody here wrote: the right-arm chain of the qmt full-body recording
(../shared/data/qmt_fullbody, 100 Hz, real accelerometers), sent as protocol text through an OS pipe with
irregularities added; the stream equals a batch capture of the frames that arrived, and every
irregularity is counted."""

from __future__ import annotations

import os
import threading
import warnings

import numpy as np
import pytest

import accmocap as am
from accmocap.angles import FLAG_MOTION
from accmocap.stream import PipeSource, StreamRunner, format_line

# One unit per segment, as in the qmt recording; the mounting is not known (identity here), so the
# angles are not anatomical: this checks the streaming path, not accuracy.
QMT_ARM = """
name = "qmt_right_arm"
[[joints]]
name = "shoulder"
parent = "world"
segment = "upper_arm"
origin = [0.0, 0.0, 0.0]
axes = "zx"
[[joints]]
name = "elbow"
parent = "upper_arm"
segment = "forearm"
origin = [0.0, -0.30, 0.0]
axes = "z"
[[joints]]
name = "wrist"
parent = "forearm"
segment = "hand"
origin = [0.0, -0.26, 0.0]
axes = "zx"
[[units]]
name = "upper_arm_right"
segment = "upper_arm"
position = [0.0, -0.15, 0.0]
[[units]]
name = "forearm_right"
segment = "forearm"
position = [0.0, -0.13, 0.0]
[[units]]
name = "hand_right"
segment = "hand"
position = [0.0, -0.05, 0.0]
"""


@pytest.mark.realdata
def test_qmt_arm_through_a_pipe_equals_batch(shared_data):
    path = shared_data / "qmt_fullbody" / "full_body_example_data.npz"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    z = np.load(path)
    model = am.model_from_toml(QMT_ARM, source="test")
    n = 2000                                                    # 20 s of the recording
    t = z["t"][:n]
    f = np.stack([z[f"{u}__acc"][:n] for u in model.unit_names], axis=1) / am.G0_MPS2   # m/s^2 -> g
    lines = [format_line(ti, fi.ravel(), seq=i) for i, (ti, fi) in enumerate(zip(t, f))]
    feed = [ln for i, ln in enumerate(lines) if not 500 <= i < 505]   # 5 frames lost
    feed.insert(1000, feed[999])                                       # one repeated
    feed.insert(1500, "12,not,a,frame")                                # one malformed
    arrived = [ln for i, ln in enumerate(lines) if not 500 <= i < 505]

    rfd, wfd = os.pipe()

    def send():
        with os.fdopen(wfd, "w") as w:
            for ln in feed:
                w.write(ln + "\n")

    sender = threading.Thread(target=send)
    sender.start()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipe = am.CapturePipeline(model, method="gravity")
    tables = []
    try:
        s = StreamRunner(pipe, PipeSource(model, rfd, name="pipe"), listeners=[tables.append]).run()
    finally:
        sender.join()
        os.close(rfd)
    assert s.frames_in == n - 5 + 1 and s.frames_out == n - 5
    assert s.dropped["repeated_time"] == 1 and s.missed == 5 and s.gaps == 1
    assert s.source_counts["malformed"] == 1 and s.unprocessed == 0

    # the reference: the arrived lines parsed here with plain float(), captured in one batch
    vals = np.array([[float(x) for x in ln.split(",")[1:]] for ln in arrived])
    rec = am.Recording(vals[:, 0], vals[:, 1:].reshape(len(vals), 3, 3), model.unit_names)
    # with the same noise covariance as the stream used (a batch capture would estimate its own from the
    # recording's static stretches, which a stream cannot see ahead of time)
    ref = am.capture(model, rec, method="gravity", noise_cov_g2=dict(zip(model.unit_names, pipe.method.noise_cov_g2_units))).angles
    q = np.concatenate([tb.q_rad for tb in tables])
    assert np.array_equal(np.isnan(q), np.isnan(ref.q_rad))
    assert np.nanmax(np.abs(q - ref.q_rad)) <= 1e-12
    for col in ("shoulder_flags", "elbow_flags", "wrist_flags"):
        assert np.array_equal(np.concatenate([tb.extra[col] for tb in tables]), ref.extra[col])
    # real arm motion: the gravity-only assumption is visibly violated in some frames, and says so
    assert ((ref.extra["wrist_flags"] & FLAG_MOTION) > 0).any()
