"""Benchmarks of logging and rendering (``quadsim bench render log``).

Both fly the course's 40 s letters path on the MuJoCo plant with the linear MPC (the product's
default flight). ``render`` renders it at the default video settings and reports frames per
second and the ratio to real time (> 1: faster than real time), plus a short HD sample;
``log`` measures what the MCAP sink adds to a flight (wall time per control step) and the
log's size, and how long ``read_run`` takes.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from quadsim.cli import common
from quadsim.log import McapSink, read_run
from quadsim.plants import make_plant
from quadsim.references import LettersPath
from quadsim.runner import simulate

TF = 40.0
HD_SECONDS = 2.0  # an HD sample this long: a full HD render on a CPU takes minutes
QUICK_SECONDS = 0.4  # `--quick`: a few frames of each


def _flight(sinks=(), repeats: int = 1) -> tuple[float, object]:
    """Fly the 40 s path (best wall time of `repeats`); returns (seconds, run)."""
    best, run = float("inf"), None
    # Built once: simulate resets it before each flight.
    controller = common.build_controller("linear", common.nominal_quad(), argparse.Namespace(ts=0.2, horizon=None))
    for _ in range(repeats):
        plant = make_plant("mujoco")
        reference = LettersPath(tf=TF)
        info = {"controller": {"name": "linear", **controller.config()}, "plant": plant.name,
                "disturbance": {"bias": 0.0, "payload": 0.0}, "reference": reference.config()}
        start = time.perf_counter()
        run = simulate(plant, controller, reference, ts=0.2, duration=TF, info=info, sinks=list(sinks))
        best = min(best, time.perf_counter() - start)
    return best, run


def bench_log(_args: argparse.Namespace) -> dict[str, dict]:
    """The 40 s path flown with and without the MCAP sink: write overhead, log size, read time."""
    with tempfile.TemporaryDirectory() as tmp:
        plain, run = _flight(repeats=2)
        path = Path(tmp) / "bench.mcap"
        logged = min(_flight([McapSink(path)])[0] for _ in range(2))
        steps = len(run.u)
        start = time.perf_counter()
        back = read_run(path)
        read_s = time.perf_counter() - start
        row = {
            "flight_s": TF, "steps": steps, "sim_wall_s": round(plain, 3), "sim+log_wall_s": round(logged, 3),
            "log_ms_per_step": round((logged - plain) / steps * 1e3, 3),
            "log_kB": round(path.stat().st_size / 1024, 1), "read_run_s": round(read_s, 3),
            "messages_per_step": None if not len(back.u) else round(_messages(path) / steps, 1),
        }
    return {"mcap": row}


def _messages(path: Path) -> int:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return make_reader(f).get_summary().statistics.message_count


def bench_render(args: argparse.Namespace) -> dict[str, dict]:
    """Video of the 40 s path at the default settings (and 2 s in HD): frames/s against real time.

    Per setting: the drawing time per frame (median, p99, max) and the frames drawn per second
    of drawing, the encoder's (ffmpeg's) CPU time, and the wall time of the whole render with
    the video seconds it produced per wall second (> 1: faster than real time).
    """
    from quadsim.render import VideoSettings, render_run

    _, run = _flight()
    quick = getattr(args, "quick", False)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, settings, clip in (
            ("default", VideoSettings(), QUICK_SECONDS if quick else None),
            ("hd", VideoSettings(width=1920, height=1080, quality="high"),
             QUICK_SECONDS if quick else HD_SECONDS),
        ):
            part = run if clip is None else _clip(run, clip)
            result = render_run(part, Path(tmp) / f"{label}.mp4", settings=settings, progress=False)
            frame_ms = result.frame_ms
            results[label] = {
                "settings": f"{settings.width}x{settings.height}@{settings.fps:g} {settings.quality}",
                "median_ms": float(np.median(frame_ms)), "p99_ms": float(np.percentile(frame_ms, 99)),
                "max_ms": float(frame_ms.max()), "frames": result.frames,
                "frames_per_s": result.frames / (frame_ms.sum() / 1e3), "encode_cpu_s": result.encode_cpu_s,
                "wall_s": result.seconds, "video_s": result.video_seconds,
                "x_real_time": result.realtime_factor,
                "backend": result.backend,
            }
    return results


def _clip(run, seconds: float):
    """The first `seconds` of a run (for the short HD sample)."""
    import dataclasses

    k = round(seconds / run.ts)
    keep = run.fine_t <= run.t[k] + 1e-9
    return dataclasses.replace(run, t=run.t[: k + 1], x=run.x[: k + 1], ref=run.ref[: k + 1], u=run.u[:k],
                               u_applied=run.u_applied[:k], diagnostics=run.diagnostics[:k],
                               fine_t=run.fine_t[keep], fine_x=run.fine_x[keep])


BENCHMARKS = {"render": bench_render, "log": bench_log}
