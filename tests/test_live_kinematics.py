"""The live page's own forward kinematics (src/accmocap/live/static/app.js, run in node) against
accmocap's (independent: kinematics.forward), for joints given with vector axes and a frame rotation
(issue 13): the page used to turn about the axis letters, which for vector axes name the joint's own
axes frame, not the parent's."""

from __future__ import annotations

import json
import shutil
import subprocess
from importlib import resources

import numpy as np
import pytest

import accmocap as am
from accmocap import BodyModel
from accmocap.live.server import model_json


def _rot(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


VECTOR_CHAIN = BodyModel.build("vector_chain", [
    {"name": "hip", "parent": "world", "segment": "thigh", "origin": [0, 0, 0],
     "axes": [[0.1, 0.99, 0.0], [0.99, -0.1, 0.2]], "limits": [[-90, 90], [-90, 90]]},
    {"name": "knee", "parent": "thigh", "segment": "shank", "origin": [0.01, -0.40, 0.02],
     "axes": [[0.0, 0.3, 0.95]], "limits": [[-120, 10]],
     "frame_rotation": _rot([0.2, 1.0, 0.1], 25).tolist()},
    {"name": "ankle", "parent": "shank", "segment": "foot", "origin": [0.0, -0.38, -0.01], "axes": "zx",
     "limits": [[-60, 60], [-30, 30]]}],
    [{"name": "t", "segment": "thigh", "position": [0.03, -0.2, 0.05]},
     {"name": "s", "segment": "shank", "position": [-0.02, -0.15, 0.04]},
     {"name": "f", "segment": "foot", "position": [0.06, -0.04, 0.0]}])


def _page_fk(info, qs):
    """Run app.js's matrix helpers and forwardKinematics (the page's code, cut from the file between its
    section markers) in node, for the model description ``info`` (:func:`model_json`) and angles ``qs``
    (n, ndof) radians."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is absent: the page's JavaScript cannot run without a browser")
    src = resources.files("accmocap.live").joinpath("static/app.js").read_text(encoding="utf-8")
    start = src.index("// ------------------------------------------------------------------ 3x3 matrices")
    end = src.index("// ------------------------------------------------------------------ drawing the figure")
    prog = (src[start:end] + "\nconst input = JSON.parse(require('fs').readFileSync(0, 'utf8'));\n"
            "process.stdout.write(JSON.stringify(input.qs.map(q => forwardKinematics(input.model, q))));\n")
    payload = json.dumps({"model": info, "qs": np.asarray(qs).tolist()})
    out = subprocess.run([node, "-e", prog], input=payload, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.parametrize("model", [VECTOR_CHAIN, am.load_model("arm")], ids=["vector axes", "arm"])
def test_page_forward_kinematics_matches_accmocap(model):
    rng = np.random.default_rng(0)
    qs = rng.uniform(-1.0, 1.0, (5, model.ndof))
    got = _page_fk(model_json(model), qs)
    for q, page in zip(qs, got):
        segs = am.forward_kinematics(model, q)
        for seg in model.segments:
            np.testing.assert_allclose(page["positions"][seg], segs[seg].p_world_m[0], atol=1e-9)
        _, p_units = am.unit_world_poses(model, q)
        for u in model.units:
            np.testing.assert_allclose(page["units"][u.name], p_units[0, u.index], atol=1e-9)


def test_the_letters_alone_draw_vector_axes_wrong():
    """The check above can fail: without the vectors (the page's letter path, as before the fix) the
    vector-axis chain is drawn centimetres off."""
    q = np.random.default_rng(1).uniform(-1.0, 1.0, VECTOR_CHAIN.ndof)
    info = model_json(VECTOR_CHAIN)
    for j in info["joints"]:
        del j["axis_vectors"], j["frame_rotation"]
    page = _page_fk(info, [q])[0]
    _, p_units = am.unit_world_poses(VECTOR_CHAIN, q)
    assert np.abs(np.asarray(page["units"]["f"]) - p_units[0, VECTOR_CHAIN.unit("f").index]).max() > 0.01
