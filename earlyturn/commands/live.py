"""Live verbs of the ``earlyturn`` command: ``live`` and ``stream-sim``.

``register(app)`` adds them to the typer app of :mod:`earlyturn.cli`. Both
confine Lab Streaming Layer to this machine unless ``--lsl-config`` names
another ``lsl_api.cfg``, or the environment's ``LSLAPICFG`` does (the default
is the loopback file shipped in the package, :data:`earlyturn.live.LOOPBACK_CONFIG`). Documented in ``docs/live.md``.
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import typer

__all__ = ["register", "live_cmd", "stream_sim_cmd"]


def _fail(message: str) -> typer.Exit:
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    return typer.Exit(code=2)


def _stop_on_signals(stop: threading.Event) -> None:
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())


def live_cmd(
    models: Path = typer.Option(..., "--models", help="Saved model: a continuous detector "
                                "(ContinuousFusion.save) or a segment fusion model "
                                "(OUT/models/fusion of `earlyturn run`)."),
    config: Path = typer.Option(None, "--config", help="TOML file with a \\[live] table "
                                "(timeout, grace, streams...; see docs/live.md)."),
    record: Path = typer.Option(None, "--record", help="Write what was received and decided "
                                "to this XDF file (replayable with `earlyturn replay`)."),
    timeout: float = typer.Option(None, "--timeout", help="Seconds of silence after which a "
                                  "stream counts as disconnected (default 0.5)."),
    duration: float = typer.Option(None, "--duration", help="Stop after this many seconds of "
                                   "frames (default: run until Ctrl-C)."),
    grace: float = typer.Option(None, "--grace", help="Seconds a frame waits for late "
                                "streams after its end (default 0.05)."),
    suffix: str = typer.Option("", "--suffix", help="Resolve every stream by its spec name plus "
                               "this suffix (as `stream-sim --suffix`)."),
    output: str = typer.Option(None, "--output-name", help="Name of the belief outlet "
                               "(default earlyturn-belief)."),
    lsl_config: Path = typer.Option(None, "--lsl-config", help="lsl_api.cfg to use (default: "
                                    "$LSLAPICFG, else the package's loopback-only file)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No per-second status lines."),
) -> None:
    """Fuse the sensors' LSL streams live, frame by frame, and publish the belief (and a
    continuous detector's act-now trigger) on an LSL outlet."""
    from dataclasses import replace

    from rich.console import Console

    from earlyturn.errors import EarlyturnError
    from earlyturn.models import ExperimentError
    from earlyturn.live import LiveConfig, LiveError, LiveSession

    console = Console(stderr=True)
    try:
        cfg = LiveConfig.from_toml(config) if config is not None else LiveConfig()
        over = {k: v for k, v in (("timeout", timeout), ("grace", grace),
                                  ("output_name", output)) if v is not None}
        cfg = replace(cfg, **over)
        if suffix:
            cfg = cfg.with_suffix(suffix)
        session = LiveSession(models, cfg, record=record, lsl_config=lsl_config,
                              keep_frames=False)  # runs for hours: keep counts, not frames
    except (LiveError, ExperimentError, EarlyturnError) as e:
        raise _fail(str(e)) from None
    stop = threading.Event()
    _stop_on_signals(stop)
    with session:
        try:
            missing = session.connect()
        except LiveError as e:
            raise _fail(str(e)) from None
        if missing:
            console.print(f"[yellow]not found yet (dropped until they appear):[/yellow] "
                          f"{', '.join(missing)}")
        rate = float(getattr(session.model, "frame_rate_", 20.0) or 20.0)
        console.print(f"publishing {cfg.output_name!r} at {rate:g} frames/s for sensors "
                      f"{session.sensors}; Ctrl-C to stop")
        every = max(1, int(round(rate)))

        def status(f: object) -> None:
            trig = getattr(f, "trigger", 0)
            if not quiet and (f.index % every == 0 or trig):  # type: ignore[attr-defined]
                console.print(repr(f))

        summary = session.run(duration=duration, stop=stop, on_frame=status)
    late = sum(summary.late.values())
    console.print(f"{summary.n_frames} frames, {summary.n_deadline} by deadline, {late} late "
                  f"samples" + (f"; recorded {summary.recording}" if summary.recording else ""))


def stream_sim_cmd(
    source: Path = typer.Argument(..., help="A recording (.xdf with its _events.tsv) or a "
                                  "dataset directory (its first recording)."),
    speed: float = typer.Option(1.0, "--speed", help="Playback speed (1 = real time)."),
    dropout: list[str] = typer.Option([], "--dropout", help="Dropout SPEC as in `earlyturn "
                                      "replay`, e.g. kinect:intervals=30-40 (repeatable)."),
    mode: str = typer.Option("disconnect", "--mode", help="disconnect (outlets close and "
                             "reopen) or stall (outlets stay, go quiet)."),
    loop: bool = typer.Option(False, "--loop", help="Start again at the end until Ctrl-C."),
    subject: str = typer.Option(None, "--subject", help="With a dataset: that subject's first "
                                "recording."),
    suffix: str = typer.Option("", "--suffix", help="Append this to every stream name."),
    wait: float = typer.Option(10.0, "--wait", help="Seconds to wait for consumers first."),
    lead: float = typer.Option(1.0, "--lead", help="Seconds between opening the outlets and "
                               "the first sample."),
    seed: int = typer.Option(0, "--seed", help="Seed of random dropout bursts."),
    lsl_config: Path = typer.Option(None, "--lsl-config", help="lsl_api.cfg to use (default: "
                                    "$LSLAPICFG, else the package's loopback-only file)."),
) -> None:
    """Play a recording out over LSL as the three sensors would (native rates, chunks)."""
    from rich.console import Console

    from earlyturn.data._errors import DataError
    from earlyturn.live import LiveError, StreamSim, load_for_streaming

    console = Console(stderr=True)
    try:
        rec = load_for_streaming(source, subject)
        sim = StreamSim(rec, speed=speed, dropout=dropout, mode=mode, loop=loop, suffix=suffix,
                        lead=lead, seed=seed, lsl_config=lsl_config)
    except (LiveError, DataError) as e:
        raise _fail(str(e)) from None
    stop = threading.Event()
    _stop_on_signals(stop)
    sim.open()
    try:
        console.print(f"streaming {rec!r} at {speed:g}x as {len(sim.names)} LSL streams"
                      f"{' (looping)' if loop else ''}")
        if wait and not sim.wait_for_consumers(wait):
            console.print("[yellow]not every stream has a consumer yet; playing anyway[/yellow]")
        log = sim.play(stop=stop)
    finally:
        sim.close()
    console.print(f"pushed {len(log.pushed)} chunks; {log.dropped} samples withheld by dropout")


def register(app: typer.Typer) -> None:
    """Add ``live`` and ``stream-sim`` to ``app``."""
    app.command("live")(live_cmd)
    app.command("stream-sim")(stream_sim_cmd)
