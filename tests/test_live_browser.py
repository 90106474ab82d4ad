"""End to end in headless Chromium: `accmocap stream arm --source sim:arm-swing --view` serves a page whose
stick figure (drawn by the page's own JavaScript forward kinematics) matches the angles written to
angles.csv, as computed by accmocap's forward kinematics."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import accmocap as am

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

pytestmark = pytest.mark.browser


def _need_browser():
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is absent: install Debian's 'chromium' package to run the live-view browser test")
    return pytest.importorskip("playwright.sync_api", reason="the 'playwright' Python package is not installed")


def _start_stream(tmp_path, *extra):
    env = dict(os.environ, PYTHONPATH=str(Path(am.__file__).parents[1]), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "accmocap", "stream", "arm", "--source", "sim:arm-swing", "--view", "--port", "0",
           "--out", str(tmp_path), *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    m = re.search(r"live view: (http://127\.0\.0\.1:\d+/)", line)
    if not m:
        proc.kill()
        raise AssertionError(f"no URL printed: {line!r} {proc.stderr.read()}")
    return proc, m.group(1)


def test_live_page_draws_the_captured_angles(tmp_path):
    sync_api = _need_browser()
    model = am.load_model("arm")
    proc, url = _start_stream(tmp_path)
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
            page = browser.new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_function("window.accmocap && window.accmocap.frames >= 30", timeout=30000)
            first = page.evaluate("window.accmocap.frames")
            page.wait_for_function(f"window.accmocap.frames > {first + 10}", timeout=30000)   # still live
            frame = page.evaluate("""() => { const f = window.accmocap.lastFrame;
                return {t: f.t, q: f.q, positions: f.positions, units: f.units}; }""")
            drawn = page.evaluate("""() => { const c = document.getElementById('figure');
                const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n; }""")
            table = page.inner_text("#joints")
            browser.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    assert not errors, errors
    assert proc.returncode == 0, err
    assert "interrupted (Ctrl-C)" in out and "frames in" in out       # a clean summary on Ctrl-C
    assert drawn > 500                                               # the figure is on the canvas
    assert all(n in table for n in model.dof_names)

    angles = am.read_angles_csv(tmp_path / "angles.csv", model)
    k = int(np.argmin(np.abs(angles.time_s - frame["t"])))
    assert abs(angles.time_s[k] - frame["t"]) < 1e-6, "the page's frame is a row of angles.csv"
    assert np.allclose(np.degrees(frame["q"]), np.degrees(angles.q_rad[k]), atol=2e-6)
    segs = am.forward_kinematics(model, angles.q_rad[k])
    for seg in model.segments:
        assert np.allclose(frame["positions"][seg], segs[seg].p_world_m[0], atol=1e-6), seg
    _, p_units = am.unit_world_poses(model, angles.q_rad[k])
    for u in model.units:
        assert np.allclose(frame["units"][u.name], p_units[0, u.index], atol=1e-6), u.name
    # not a trivial pose: the forearm is off the vertical line through the shoulder
    assert np.linalg.norm(np.asarray(frame["units"]["fa_far"])[[0, 2]]) > 0.05


def test_live_page_shows_uncertainty_and_flags():
    """A method that reports standard deviations: the page's table shows them in degrees, flags by name."""
    sync_api = _need_browser()
    from accmocap.live import LiveServer
    model = am.load_model("arm")
    n = 5
    q = np.radians(np.tile([20.0, 10.0, 45.0], (n, 1)))
    sd = np.radians(np.tile([1.5, 0.25, 3.0], (n, 1)))
    flags = {"shoulder_flags": np.zeros(n, np.int64), "elbow_flags": np.full(n, 1 | 8, np.int64)}
    table = am.AnglesTable(np.arange(n) / 100.0, q, model.dof_names, sd, flags)
    with LiveServer(model, port=0) as server, sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        page = browser.new_page()
        page.goto(server.url)
        page.wait_for_function("window.accmocap && window.accmocap.connected && window.accmocap.model", timeout=30000)
        server.publish(table)
        server.flush()
        page.wait_for_function(f"window.accmocap.frames >= {n}", timeout=30000)
        page.wait_for_function("document.querySelector('#joints tbody tr .sd').textContent !== ''", timeout=30000)
        cells = page.evaluate("""() => [...document.querySelectorAll('#joints tbody tr')].map(r =>
            [r.dataset.dof, r.querySelector('.q').textContent, r.querySelector('.sd').textContent,
             r.querySelector('.fl').textContent, r.classList.contains('flagged')])""")
        browser.close()
    assert cells == [["shoulder_1", "20.0", "1.50", "", False], ["shoulder_2", "10.0", "0.25", "", False],
                     ["elbow_1", "45.0", "3.00", "singular unit_excluded", True]]
