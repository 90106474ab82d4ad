"""The live server without a browser: its HTTP routes and WebSocket messages, and Ctrl-C on `stream --view`."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

aiohttp = pytest.importorskip("aiohttp", reason="the live view needs the optional aiohttp (pip install \"accmocap[live]\")")

import accmocap as am
from accmocap.live import LiveServer
from accmocap.stream import SimSource, StreamRunner


def test_server_routes_and_frames_over_websocket():
    m = am.load_model("arm")
    server = LiveServer(m, port=0, method="gravity", max_msg_hz=1e6).start()
    tables = []

    async def client():
        async with aiohttp.ClientSession() as s:
            async with s.get(server.url) as r:
                assert r.status == 200 and "accmocap live" in await r.text()
            async with s.get(server.url + "static/app.js") as r:
                body = await r.text()
                assert r.status == 200 and "forwardKinematics" in body
            async with s.get(server.url + "static/..%2Fserver.py") as r:
                assert r.status == 404
            async with s.get(server.url + "model.json") as r:
                info = await r.json()
                assert info["dof_names"] == m.dof_names and len(info["units"]) == 4
            async with s.ws_connect(server.url + "ws") as ws:
                hello = json.loads((await ws.receive()).data)
                assert hello["type"] == "hello" and hello["model"]["name"] == "arm"
                while server.clients < 1:
                    await asyncio.sleep(0)
                loop = asyncio.get_running_loop()
                src = SimSource(m, "arm-swing", realtime=False, duration_s=0.2, batch=5)
                runner = StreamRunner(am.CapturePipeline(m, method="gravity"), src,
                                      listeners=[tables.append, server.publish])
                await loop.run_in_executor(None, runner.run)
                server.end(runner.summary.format())
                rows = []
                while True:
                    msg = json.loads((await ws.receive()).data)
                    if msg["type"] == "end":
                        assert "20 frames in, 20 out" in msg["summary"]
                        break
                    rows += msg["rows"]
                return rows

    try:
        rows = asyncio.run(client())
    finally:
        server.close()
    q = np.concatenate([t.q_rad for t in tables])
    assert [r["i"] for r in rows] == list(range(20))          # every row sent, in order
    assert np.allclose([r["q"] for r in rows], q, atol=0, rtol=0)
    sd = np.concatenate([t.sd_rad for t in tables])
    assert np.allclose([r["sd"] for r in rows], sd, atol=0, rtol=0)   # every DOF's sd sent with its angle


def test_static_page_loads_nothing_from_elsewhere():
    static = Path(am.__file__).parent / "live" / "static"
    files = sorted(static.iterdir())
    assert {f.name for f in files} >= {"index.html", "app.js", "style.css"}
    for f in files:
        text = f.read_text()
        assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}", text, re.I), f.name   # no CDN, no remote URL


def test_stream_view_stops_cleanly_on_ctrl_c(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(Path(am.__file__).parents[1]), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "accmocap", "stream", "arm", "--source", "sim:arm-swing",
                             "--view", "--port", "0", "--out", str(tmp_path), "--save-state", str(tmp_path / "s.npz")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        url = re.search(r"(http://127\.0\.0\.1:\d+/)", proc.stdout.readline()).group(1)

        async def wait_frames():
            async with aiohttp.ClientSession() as s, s.ws_connect(url + "ws") as ws:
                n = 0
                while n < 10:
                    msg = json.loads((await ws.receive()).data)
                    n += len(msg.get("rows", []))

        asyncio.run(asyncio.wait_for(wait_frames(), 60))
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "interrupted (Ctrl-C)" in out
    n_in = int(re.search(r"(\d+) frames in", out).group(1))
    n_out = int(re.search(r"(\d+) out", out).group(1))
    rows = (tmp_path / "angles.csv").read_text().splitlines()
    assert n_out >= 10 and len(rows) == n_out + 1 and n_in == n_out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["frames_out"] == n_out and summary["stop_reason"] == "interrupted (Ctrl-C)"
    assert (tmp_path / "s.npz").exists()
