"""``accmocap batch`` prints a working Dask dashboard address: opened while the batch runs, it answers
HTTP 200 (loopback only)."""

from __future__ import annotations

import re
import urllib.request

import click
import pytest

from accmocap.cli import main

from _batch_data import make_study

pytest.importorskip("dask.distributed", reason="dask[distributed] is not installed: pip install '.[batch]'")
pytest.importorskip("bokeh", reason="bokeh is not installed (the dashboard needs it): pip install '.[batch]'")


def test_batch_prints_a_dashboard_that_answers(tmp_path, monkeypatch):
    manifest = make_study(tmp_path / "study", n=1, duration_s=1.0)
    seen = {}
    echo = click.echo

    def spy(message=None, *args, **kwargs):
        m = re.search(r"dashboard: (\S+)", str(message))
        if m and "url" not in seen:          # the cluster is up while this line is printed
            seen["url"] = m.group(1)
            with urllib.request.urlopen(seen["url"], timeout=30) as resp:
                seen["status"] = resp.status
                seen["body"] = resp.read(4096).decode("utf-8", "replace")
        return echo(message, *args, **kwargs)

    monkeypatch.setattr(click, "echo", spy)
    assert main(["batch", str(manifest), "--model", "arm", "--out", str(tmp_path / "out"), "--workers", "1"]) == 0
    assert "url" in seen, "batch printed no dashboard address"
    assert re.fullmatch(r"http://127\.0\.0\.1:\d+/status", seen["url"]), seen["url"]   # loopback, a free port
    assert seen["status"] == 200
    assert "<html" in seen["body"].lower()             # the bokeh page, not an error text
