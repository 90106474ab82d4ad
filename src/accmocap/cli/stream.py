"""The ``stream`` command: live capture from a serial port, UDP, stdin, a recording or the simulator."""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

import click

from .. import CapturePipeline, load_model
from ..stream import AnglesCsvWriter, StreamRunner, load_state, open_source, save_state
from ..stream.protocol import LAYOUTS
from . import cli
from ..capture.options import MethodOptionError
from ._method_options import method_option_flags, settings_from


def _positive(param, value):
    """A click callback: a finite number > 0 (click's FloatRange lets NaN through)."""
    import math
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"{value} is not a finite number > 0", param=param)
    return value


class _StatusLine:
    """A status line on stderr, rewritten in place at most ``hz`` times a second (terminals only)."""

    def __init__(self, enabled: bool, hz: float = 4.0):
        self.enabled = enabled
        self.interval = 1.0 / hz
        self.last = 0.0
        self.shown = False

    def __call__(self, runner) -> None:
        now = time.perf_counter()
        if now - self.last < self.interval:
            return
        self.last = now
        if self.enabled:
            sys.stderr.write("\r\x1b[K" + runner.status_line())
            sys.stderr.flush()
            self.shown = True

    def clear(self) -> None:
        if self.shown:
            sys.stderr.write("\r\x1b[K")
            sys.stderr.flush()


@cli.command()
@click.argument("model")
@click.option("--source", "source_spec", required=True,
              help="a recording CSV or protocol-line file, serial:PORT[:BAUD], udp:HOST:PORT, - (stdin), "
                   "or sim:MOTION (e.g. sim:arm-swing)")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="output folder: angles.csv (written as frames come) and summary.json")
@click.option("--method", default="auto", show_default=True, help="capture method")
@click.option("--calibration", "calibrations", multiple=True, type=click.Path(),
              help="calibration file(s); repeat to combine")
@click.option("--view", is_flag=True, help="serve a live 3-D view in the browser")
@click.option("--host", default="127.0.0.1", show_default=True, help="address the view binds to")
@click.option("--port", type=click.IntRange(0, 65535), default=8765, show_default=True,
              help="port of the view; 0 = any free port")
@click.option("--duration", type=float, default=None, callback=lambda c, p, v: _positive(p, v),
              help="stop after this many seconds of data (> 0)")
@click.option("--frames", "max_frames", type=click.IntRange(min=1), default=None,
              help="stop after this many frames written (>= 1)")
@click.option("--realtime", "pace", flag_value="realtime", default=None,
              help="replay a recording at the pace of its timestamps (default: as fast as possible)")
@click.option("--fast", "pace", flag_value="fast", help="run the simulator as fast as possible (default: real time)")
@click.option("--layout", type=click.Choice(list(LAYOUTS)), default=None,
              help="the line layout of a text source (t: time then readings; seq,t: a frame counter first; "
                   "seq,t,bad: and a bad-unit mask last); default: a header line, else the first data line, "
                   "fixes it for the whole stream")
@click.option("--rate", type=float, default=None, callback=lambda c, p, v: _positive(p, v),
              help="frame rate, Hz: of the simulator (default 100), else the sender's nominal rate for gap "
                   "detection (default: estimated)")
@click.option("--seed", type=int, default=0, show_default=True, help="simulator seed")
@click.option("--resume", "resume", type=click.Path(dir_okay=False), default=None,
              help="start from a state saved with --save-state")
@click.option("--save-state", "save_path", type=click.Path(dir_okay=False), default=None,
              help="save the pipeline state at the end (to resume later)")
@method_option_flags
def stream(model, source_spec, out_dir, method, calibrations, view, host, port, duration, max_frames, pace, layout,
           rate, seed, resume, save_path, **options):
    """Capture MODEL live from SOURCE, writing OUT/angles.csv as frames arrive.

    Stops at the end of a finite source, on Ctrl-C, or after --duration / --frames, and always
    prints a summary: frames in, frames out, dropped and why, lost before arrival, malformed lines.
    """
    settings = settings_from(options)
    if settings.smooth:
        raise MethodOptionError("--smooth needs the whole recording (an offline smoother): use `accmocap capture`")
    m = load_model(model)
    cal = None
    if calibrations:
        from ..calibrate import load_calibrations
        cal = load_calibrations(calibrations, m)
    from ..capture.methods import default_method
    pipeline = CapturePipeline(m, method=method, calibration=cal,
                               **settings.method_options(m, default_method(m) if method == "auto" else method))
    realtime = None if pace is None else pace == "realtime"
    state = load_state(pipeline, resume) if resume else None
    source = open_source(source_spec, m, realtime=realtime, rate_hz=100.0 if rate is None else rate, seed=seed,
                         after_s=None if state is None else state.get("last_time"), layout=layout)
    writer = None
    out = None
    if out_dir:
        out = Path(out_dir)
        writer = AnglesCsvWriter(out / "angles.csv")
    else:
        click.echo("note: no --out folder: the angles are not saved", err=True)
    server = None
    listeners = []
    status = _StatusLine(sys.stderr.isatty())
    if view:
        from ..live import LiveServer
        server = LiveServer(m, host=host, port=port, method=pipeline.method.name).start()
        listeners.append(server.publish)
        click.echo(f"live view: {server.url}  (Ctrl-C to stop)")
        if host not in ("127.0.0.1", "localhost", "::1"):
            click.echo(f"note: the view is bound to {host}: other machines on the network can open it", err=True)
        sys.stdout.flush()

    def progress(runner):
        status(runner)
        if server is not None:
            s = runner.summary
            server.stats = {"frames_out": s.frames_out, "dropped": sum(s.dropped.values()), "missed": s.missed,
                            "malformed": runner.source.counts().get("malformed", 0), "rate_hz": runner.recent_rate_hz()}
            server.flush()

    runner = StreamRunner(pipeline, source, writer=writer, listeners=listeners, state=state,
                          nominal_rate_hz=rate if not source_spec.startswith("sim:") else None, on_progress=progress)
    click.echo(f"streaming '{m.name}' from {source.name} with method '{pipeline.method.name}'"
               + (f" -> {out / 'angles.csv'}" if out else ""), err=True)

    def on_signal(signum, frame):
        # first Ctrl-C (or SIGTERM): finish the current chunk and stop cleanly, with the summary and
        # summary.json; a second one interrupts at once (the summary is still written)
        if runner.stopping:
            raise KeyboardInterrupt
        runner.stop("interrupted (Ctrl-C)" if signum == signal.SIGINT else "terminated (SIGTERM)")

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        summary = runner.run(max_frames=max_frames, duration_s=duration)
    except KeyboardInterrupt:
        summary = runner.summary
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        status.clear()
        source.close()
        if writer is not None:
            writer.close()
    text = summary.format()
    if server is not None:
        server.end(text)
        server.close()
    click.echo(text)
    if out is not None:
        d = summary.to_dict()
        d["method"] = pipeline.method.name
        d["method_options"] = settings.to_summary()
        from ..io.files import replacing
        with replacing(out / "summary.json") as tmp:
            tmp.write_text(json.dumps(d, indent=2))
        click.echo(f"wrote {out / 'angles.csv'}")
    if save_path:
        save_state(pipeline, runner.state, save_path)
        click.echo(f"saved the pipeline state to {save_path} (resume with --resume {save_path})")
