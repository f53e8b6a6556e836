"""Video: interpolation, backend choice, and a short real render (frame count, size, content, motion)."""

from __future__ import annotations

import os

import imageio_ffmpeg
import numpy as np
import pytest
from flight_helpers import PDController

from quadsim import gl
from quadsim import state as S
from quadsim.log import McapSink, read_log
from quadsim.plants import make_plant
from quadsim.references import LettersPath
from quadsim.render import (
    VideoSettings,
    _slerp,
    frame_times,
    interpolate_poses,
    load_render_model,
    render_run,
    render_still,
    simplify,
)
from quadsim.runner import simulate


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A 3 s MuJoCo flight along the letters path, logged."""
    path = tmp_path_factory.mktemp("render") / "flight.mcap"
    plant = make_plant("mujoco")
    reference = LettersPath(tf=4.0)
    controller = PDController(plant.params)
    info = {"controller": {"name": "pd"}, "plant": "mujoco", "reference": reference.config()}
    simulate(plant, controller, reference, ts=0.2, duration=3.0, info=info, sinks=[McapSink(path)])
    return read_log(path)


@pytest.fixture(scope="module")
def backend():
    try:
        return gl.configure()
    except gl.GLUnavailable as exc:
        pytest.skip(f"no offscreen OpenGL backend: {exc}")


def test_frames_are_interpolated_from_the_physics_samples(flight):
    run = flight.run
    times = frame_times(run, 30.0)
    assert len(times) == int(3.0 * 30) + 1 and times[-1] == pytest.approx(3.0)
    # At the samples themselves the interpolation returns them exactly.
    pos, quat = interpolate_poses(run, run.fine_t)
    assert np.allclose(pos, run.fine_x[:, S.POS], atol=1e-15)
    for q, x in zip(quat, run.fine_x):
        assert np.allclose(S.quat_to_matrix(q), S.euler_to_matrix(*x[S.ANGLES]), atol=1e-12)
    # Halfway between two samples: the mean position, the half-way rotation.
    mid = 0.5 * (run.fine_t[40] + run.fine_t[41])
    pos, _ = interpolate_poses(run, np.array([mid]))
    assert np.allclose(pos[0], 0.5 * (run.fine_x[40, S.POS] + run.fine_x[41, S.POS]), atol=1e-14)


def test_a_diverged_run_is_drawn_until_it_diverged(flight):
    import dataclasses

    fine_x = flight.run.fine_x.copy()
    fine_x[100:] = np.nan
    run = dataclasses.replace(flight.run, fine_x=fine_x)
    times = frame_times(run, 30.0)
    assert times[-1] <= run.fine_t[99] and times[-1] > run.fine_t[99] - 1 / 30
    assert np.all(np.isfinite(interpolate_poses(run, times)[0]))


def test_slerp_halves_the_angle_and_takes_the_short_way():
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    angle = 1.2
    q1 = np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])
    half = _slerp(q0, q1, 0.5)
    assert np.allclose(half, [np.cos(angle / 4), 0, 0, np.sin(angle / 4)])
    assert np.allclose(_slerp(q0, -q1, 0.5), half)  # -q1 is the same rotation


def test_trail_simplification_stays_within_its_tolerance(flight, rng):
    points = np.cumsum(rng.normal(size=(400, 3)) * 0.01, axis=0)  # a wiggly random walk [m]
    for path in (points, flight.run.fine_x[:, S.POS]):
        keep = simplify(path, 0.005)
        assert keep[0] == 0 and keep[-1] == len(path) - 1 and len(keep) < len(path)
        a, b = path[keep[:-1]], path[keep[1:]]
        ab = b - a
        along = np.einsum("pij,ij->pi", path[:, None] - a[None], ab) / np.maximum((ab * ab).sum(1), 1e-300)
        s = np.clip(along, 0, 1)
        gap = np.linalg.norm(path[:, None] - (a[None] + s[..., None] * ab[None]), axis=2).min(axis=1)
        assert gap.max() <= 0.005 + 1e-12


def test_a_missing_backend_names_the_package_to_install(monkeypatch):
    monkeypatch.setattr(gl, "_chosen", None)
    monkeypatch.setattr(gl, "probe", lambda backend: "AttributeError: no attribute 'glGetError'")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(gl.GLUnavailable, match="libegl1 libopengl0 libgl1-mesa-dri.*libosmesa6"):
        gl.choose()
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    with pytest.raises(gl.GLUnavailable, match="MUJOCO_GL=osmesa does not work.*install libosmesa6"):
        gl.choose()


def test_osmesa_is_the_fallback_when_egl_fails(monkeypatch):
    monkeypatch.setattr(gl, "_chosen", None)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    tried = []

    def probe(backend):
        tried.append(backend)
        return "EGL: no display" if backend == "egl" else None

    monkeypatch.setattr(gl, "probe", probe)
    assert gl.choose() == "osmesa" and tried == ["egl", "osmesa"]


def _rotor_centroid(frame: np.ndarray) -> np.ndarray | None:
    """Pixel centroid of the orange rotors (the overlays are yellow, magenta and green)."""
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    mask = (r > 150) & (g < 120) & (b < 90) & (r - g > 70)
    if mask.sum() < 3:
        return None
    rows, cols = np.nonzero(mask)
    return np.array([cols.mean(), rows.mean()])


@pytest.mark.render
def test_a_short_video_renders_with_the_expected_frames_and_motion(flight, backend, tmp_path):
    settings = VideoSettings(width=320, height=180, fps=15, camera="overview")
    out = tmp_path / "flight.mp4"
    result = render_run(flight.run, out, model=load_render_model(flight.model_xml), settings=settings,
                        progress=False)
    expected = int(3.0 * 15) + 1
    assert result.frames == expected and out.stat().st_size > 1000
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    assert tuple(meta["size"]) == (320, 180) and meta["fps"] == pytest.approx(15)
    frames = [np.frombuffer(f, np.uint8).reshape(180, 320, 3) for f in reader]
    assert len(frames) == expected
    for frame in frames[:: len(frames) // 5]:
        assert frame.std() > 10, "a blank frame"
    first, last = _rotor_centroid(frames[0]), _rotor_centroid(frames[-1])
    assert first is not None and last is not None, "the quad is in view"
    assert np.linalg.norm(last - first) > 10, "the quad moves across the frames"


@pytest.mark.render
def test_chase_camera_still_has_caption_and_overlays(flight, backend, tmp_path):
    from PIL import Image

    out = render_still(flight.run, tmp_path / "still.png", 2.0, model=load_render_model(flight.model_xml),
                       settings=VideoSettings(width=320, height=180))
    image = np.asarray(Image.open(out))
    assert image.shape == (180, 320, 3)
    band = image[:10]
    assert band.max() > 200 and np.median(band) < 60, "white caption text on a dark band"
    trail = (image[..., 0] > 180) & (image[..., 1] < 140) & (image[..., 2] > 160)  # magenta trail
    assert trail.sum() > 5


@pytest.mark.render
def test_render_cli_writes_a_still_and_a_video(flight, backend, tmp_path, capsys):
    from quadsim import cli
    from quadsim.log import write_run

    log = write_run(flight.run, tmp_path / "cli.mcap")
    assert cli.main(["render", str(log), "--at", "1.5", "--width", "160", "--height", "90"]) == 0
    assert log.with_suffix(".png").stat().st_size > 1000
    out = tmp_path / "clip.mp4"
    assert cli.main(["render", str(log), "-o", str(out), "--width", "160", "--height", "90", "--fps", "10",
                     "--camera", "overview"]) == 0
    assert "31 frames 160x90 at 10 fps" in capsys.readouterr().out and out.stat().st_size > 1000


def test_bench_lists_the_logging_and_rendering_benchmarks():
    from quadsim.cli import bench, common

    assert {"render", "log"} <= set(common.collect(bench.BENCH_MODULES, "BENCHMARKS"))


@pytest.mark.render
def test_the_backend_works_in_this_process_after_mujoco_was_imported(backend):
    import mujoco

    assert os.environ["MUJOCO_GL"] == backend
    assert mujoco.GLContext is mujoco.rendering.classic.gl_context.GLContext
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    with mujoco.Renderer(model, 8, 8) as renderer:
        renderer.update_scene(mujoco.MjData(model))
        assert renderer.render().shape == (8, 8, 3)


@pytest.mark.render
def test_a_still_outside_the_flight_is_refused(backend, tmp_path, capsys):
    from quadsim import cli

    log = tmp_path / "hover.mcap"
    assert cli.main(["fly", "--reference", "hover", "--duration", "0.4", "--no-video", "--log", str(log)]) == 0
    for at in ("-1", "5"):
        assert cli.main(["render", str(log), "--at", at, "-o", str(tmp_path / "x.png")]) == 2
        assert "outside the flight" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
