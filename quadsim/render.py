"""Offscreen MuJoCo video of a run: the quad, the reference path, the flown trail, the MPC horizon.

Frames are drawn at a fixed video rate from the run's physics-rate samples (position linearly
interpolated, attitude by quaternion slerp), so the video is smooth whatever the control period.
The overlays are visual-only line geoms appended to the renderer's scene after each
``update_scene``; the caption is drawn with Pillow; the MP4 (H.264, yuv420p) is encoded by
imageio-ffmpeg's ffmpeg while the next frames render.

Call :func:`quadsim.gl.configure` (``render_run`` does) before the first render, so that the
process uses a working offscreen OpenGL backend.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import time
from pathlib import Path

import mujoco
import numpy as np

from quadsim import foxglove, gl
from quadsim import state as S
from quadsim.log import read_log, reference_curve
from quadsim.outputs import replaced_atomically
from quadsim.params import DEFAULT_SCENE, load_model
from quadsim.references import reference_from_config
from quadsim.runner import Run

CAMERAS = ("chase", "overview")
# The trail keeps only the vertices needed to stay within this distance of the flown path [m]:
# each segment is one geom (~20 us of llvmpipe time), and the path is mostly straight.
TRAIL_TOLERANCE = 0.005

# Containers the H.264 video can be written in (ffmpeg picks the container by the file's suffix).
VIDEO_SUFFIXES = (".mp4", ".mkv", ".mov")


@dataclasses.dataclass(frozen=True)
class VideoSettings:
    """How to render a video.

    Attributes:
        width, height: frame size [pixels]; even numbers (H.264 with yuv420p).
        fps: video frame rate [frames/s].
        camera: ``chase`` (follows the quad) or ``overview`` (fixed, sees the whole path).
        quality: ``fast`` (no shadows, floor reflection, skybox or multisampling: faster than
            real time on 2 CPU cores with llvmpipe) or ``high`` (all of them, for HD renders).
        caption: draw time, controller and thrusts on each frame.
        crf: H.264 constant rate factor (lower is better and bigger; 23 is ffmpeg's default).
    """

    width: int = 640
    height: int = 360
    fps: float = 30.0
    camera: str = "chase"
    quality: str = "fast"
    caption: bool = True
    crf: int = 23

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16 or self.width % 2 or self.height % 2:
            raise ValueError(f"video size must be even and >= 16 pixels, got {self.width}x{self.height}")
        if not self.fps > 0:
            raise ValueError(f"fps must be > 0, got {self.fps}")
        if self.camera not in CAMERAS:
            raise ValueError(f"unknown camera {self.camera!r}; choose one of {', '.join(CAMERAS)}")
        if self.quality not in ("fast", "high"):
            raise ValueError(f"quality must be 'fast' or 'high', got {self.quality!r}")


@dataclasses.dataclass(frozen=True)
class RenderResult:
    """What a render produced: the file, the frame count and size, and the wall time [s].

    ``frame_ms`` holds each frame's drawing time [ms] (scene, overlays, caption; not the
    encoding) and ``encode_cpu_s`` the CPU time of the ffmpeg process that encoded them (it
    runs beside the drawing, so the two overlap in wall time).
    """

    path: Path
    frames: int
    width: int
    height: int
    fps: float
    seconds: float
    backend: str
    frame_ms: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0), repr=False)
    encode_cpu_s: float | None = None

    @property
    def video_seconds(self) -> float:
        return self.frames / self.fps

    @property
    def realtime_factor(self) -> float:
        """Video seconds rendered per wall-clock second (> 1: faster than real time)."""
        return self.video_seconds / self.seconds if self.seconds > 0 else float("inf")


def _finite_samples(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """Fine samples up to the last finite one (a diverged run is drawn until it diverged)."""
    ok = np.all(np.isfinite(run.fine_x[:, np.r_[S.ANGLES, S.POS]]), axis=1)
    last = len(ok) if ok.all() else int(np.argmin(ok))
    if last == 0:
        raise ValueError("the run has no finite state to render")
    return run.fine_t[:last], run.fine_x[:last]


def _slerp(q0: np.ndarray, q1: np.ndarray, w: float) -> np.ndarray:
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # q and -q are the same rotation: take the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly equal: linear is exact enough and avoids dividing by sin(0)
        q = q0 + w * (q1 - q0)
    else:
        theta = np.arccos(dot)
        q = (np.sin((1 - w) * theta) * q0 + np.sin(w * theta) * q1) / np.sin(theta)
    return q / np.linalg.norm(q)


def frame_times(run: Run, fps: float) -> np.ndarray:
    """Video frame times [s]: every 1/fps from the first to the last finite sample."""
    t, _ = _finite_samples(run)
    n = int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
    return t[0] + np.arange(n) / fps


def interpolate_poses(run: Run, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3) [m] and quaternions (n, 4) (w, x, y, z) of the body at the given times."""
    t, x = _finite_samples(run)
    quats = np.array([S.matrix_to_quat(S.euler_to_matrix(*xi[S.ANGLES])) for xi in x])
    times = np.clip(times, t[0], t[-1])
    idx = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 1)
    pos, quat = np.empty((len(times), 3)), np.empty((len(times), 4))
    for j, (tj, i) in enumerate(zip(times, idx)):
        if i + 1 >= len(t):
            pos[j], quat[j] = x[i, S.POS], quats[i]
            continue
        w = (tj - t[i]) / (t[i + 1] - t[i])
        pos[j] = (1 - w) * x[i, S.POS] + w * x[i + 1, S.POS]
        quat[j] = _slerp(quats[i], quats[i + 1], w)
    return pos, quat


def simplify(points: np.ndarray, tolerance: float) -> np.ndarray:
    """Indices of a polyline's vertices to keep so that it stays within ``tolerance`` of all points.

    Ramer-Douglas-Peucker: keep the ends, then recursively the point farthest from the chord
    while it is farther than the tolerance. points: (n, 3) [m]; returns sorted indices.
    """
    n = len(points)
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, dtype=bool)
    keep[[0, n - 1]] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        chord = points[j] - points[i]
        rel = points[i + 1 : j] - points[i]
        length = np.linalg.norm(chord)
        if length > 0:
            dist = np.linalg.norm(np.cross(rel, chord / length), axis=1)
        else:
            dist = np.linalg.norm(rel, axis=1)
        far = int(np.argmax(dist))
        if dist[far] > tolerance:
            m = i + 1 + far
            keep[m] = True
            stack += [(i, m), (m, j)]
    return np.flatnonzero(keep)


def _reference_points(run: Run) -> np.ndarray | None:
    config = run.info.get("reference")
    if config:
        curve = reference_curve(reference_from_config(config))
        if curve is not None:
            return curve
    if run.path_xy is not None:
        z = run.final_ref[2] if run.final_ref is not None else 0.0
        return np.column_stack([run.path_xy, np.full(len(run.path_xy), z)])
    return None


class _Overlay:
    """Appends visual-only geoms (lines, a marker) to a renderer's scene for one frame."""

    def __init__(self, scene: mujoco.MjvScene) -> None:
        self.scene = scene
        self._eye = np.eye(3).ravel()

    def _next(self) -> mujoco.MjvGeom | None:
        if self.scene.ngeom >= self.scene.maxgeom:
            return None
        geom = self.scene.geoms[self.scene.ngeom]
        self.scene.ngeom += 1
        return geom

    def polyline(self, points: np.ndarray, rgba, width: float) -> None:
        rgba = np.asarray(rgba, dtype=np.float32)
        for a, b in itertools.pairwise(points):
            geom = self._next()
            if geom is None:
                return
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), self._eye, rgba)
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, width, a, b)

    def marker(self, pos: np.ndarray, rgba, radius: float) -> None:
        geom = self._next()
        if geom is not None:
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, radius),
                                np.asarray(pos, float), self._eye, np.asarray(rgba, dtype=np.float32))


def _caption_font(height: int):
    from PIL import ImageFont

    return ImageFont.load_default(size=max(10, height // 26))


def _draw_caption(frame: np.ndarray, text: str, font) -> None:
    """Draw text on a dark band at the top of frame (in place)."""
    from PIL import Image, ImageDraw

    band_h = int(font.size * 1.6)
    band = Image.fromarray(frame[:band_h])
    dark = Image.new("RGB", band.size, (0, 0, 0))
    band = Image.blend(band, dark, 0.55)
    ImageDraw.Draw(band).text((font.size // 2, int(font.size * 0.25)), text, fill=(255, 255, 255), font=font)
    frame[:band_h] = np.asarray(band)


def controller_label(run: Run) -> str:
    """'CONTROLLER on PLANT' for the caption, from the run's configuration."""
    controller = run.info.get("controller") or {}
    name = controller.get("name", "controller") if isinstance(controller, dict) else str(controller)
    plant = run.info.get("plant")
    return f"{name} on {plant}" if plant else str(name)


class FrameRenderer:
    """Draws frames of one run at arbitrary times (used by the video and the PNG stills).

    Args:
        run: the run to draw.
        model: the nominal model (the log's attachment, or models/scene.xml).
        settings: size, camera, quality, caption.
    """

    def __init__(self, run: Run, model: mujoco.MjModel, settings: VideoSettings) -> None:
        self.run, self.settings = run, settings
        self.backend = gl.configure()
        high = settings.quality == "high"
        # A private copy: the settings below must not change the caller's model.
        self.model = model = copy.deepcopy(model)
        # The offscreen buffer must hold the frame: grow it rather than fail on a large --width.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, settings.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, settings.height)
        if not high:
            # llvmpipe spends ~40 % of a frame on 4x multisampling; lines get a little jagged.
            model.vis.quality.offsamples = 0
        self.data = mujoco.MjData(model)
        self.renderer = mujoco.Renderer(model, settings.height, settings.width)
        flags = self.renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = high
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = high
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = high  # the cameras look down: the sky is rarely seen
        self.reference = _reference_points(run)
        self.fine_t, fine_x = _finite_samples(run)
        self.fine_pos = fine_x[:, S.POS]
        self._trail_idx = simplify(self.fine_pos, TRAIL_TOLERANCE)
        self.font = _caption_font(settings.height) if settings.caption else None
        self.label = controller_label(run)
        self._line = max(1.0, settings.height / 240)

    def close(self) -> None:
        """Free the offscreen GL context."""
        self.renderer.close()

    def _step_at(self, t: float) -> int:
        """Index of the control step whose command is held at time t (clipped to the run)."""
        if not len(self.run.u):
            return -1
        k = int(np.searchsorted(self.run.t, t + 1e-9, side="right")) - 1
        return min(max(k, 0), len(self.run.u) - 1)

    def frame(self, t: float, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """RGB frame (height, width, 3) uint8 with the body at pos/quat at time t."""
        self.data.qpos[:3], self.data.qpos[3:7] = pos, quat
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self.settings.camera)
        overlay = _Overlay(self.renderer.scene)
        if self.reference is not None:
            overlay.polyline(self.reference, foxglove.REFERENCE_RGBA, self._line * 1.5)
        n_done = int(np.searchsorted(self.fine_t, t, side="right"))
        trail_idx = self._trail_idx[self._trail_idx < n_done]
        trail = np.vstack([self.fine_pos[trail_idx], pos[None]])
        overlay.polyline(trail, foxglove.TRAIL_RGBA, self._line * 2)
        k = self._step_at(t)
        if k >= 0:
            predicted = self.run.diagnostics[k].predicted
            if predicted is not None:
                pts = np.asarray(predicted)[:, S.POS]
                pts = pts[np.all(np.isfinite(pts), axis=1)]
                overlay.polyline(pts, foxglove.PREDICTION_RGBA, self._line * 2)
            overlay.marker(self.run.ref[k, :3], foxglove.REFERENCE_RGBA, 0.04)
        image = self.renderer.render().copy()
        if self.font is not None:
            _draw_caption(image, self.caption(t, k), self.font)
        return image

    def caption(self, t: float, k: int) -> str:
        """The on-frame text at time t [s] during control step k (-1 before the first)."""
        thrusts = " ".join(f"{u:.2f}" for u in self.run.u_applied[k]) if k >= 0 else "-"
        return f"t = {t:5.2f} s   {self.label}   u = [{thrusts}]"


def load_render_model(model_xml: str | None) -> mujoco.MjModel:
    """The log's attached MJCF compiled, or the default scene for logs without one."""
    if model_xml:
        return mujoco.MjModel.from_xml_string(model_xml)
    return load_model(DEFAULT_SCENE)


def render_run(run: Run, out: str | Path, *, model: mujoco.MjModel | None = None,
               settings: VideoSettings = VideoSettings(), progress: bool = True) -> RenderResult:
    """Render a run to an MP4 (H.264) file.

    Args:
        run: the run (from ``simulate`` or ``read_run``).
        out: the .mp4 to write (folders are created).
        model: nominal model to draw; default models/scene.xml.
        settings: size, rate, camera, quality.
        progress: show a tqdm progress bar on stderr.

    Raises:
        quadsim.gl.GLUnavailable: no offscreen OpenGL backend works (the message says what to install).
    """
    import imageio_ffmpeg
    from tqdm import tqdm

    out = Path(out)
    model = model if model is not None else load_model(DEFAULT_SCENE)
    drawer = FrameRenderer(run, model, settings)
    times = frame_times(run, settings.fps)
    positions, quats = interpolate_poses(run, times)
    start, children = time.perf_counter(), _children_cpu_s()
    frame_ms = np.empty(len(times))
    # Encoded under a temporary name: an interrupted or failed render leaves no half video.
    with replaced_atomically(out) as partial:
        writer = imageio_ffmpeg.write_frames(
            str(partial), (settings.width, settings.height), fps=settings.fps, codec="libx264", quality=None,
            macro_block_size=2, ffmpeg_log_level="error",
            output_params=["-crf", str(settings.crf), "-preset", "veryfast", "-movflags", "+faststart"])
        writer.send(None)  # starts ffmpeg
        try:
            frames = tqdm(zip(times, positions, quats), total=len(times), unit="frame", desc="render",
                          disable=None if progress else True, leave=False)
            for i, (t, p, q) in enumerate(frames):
                frame_start = time.perf_counter()
                image = drawer.frame(float(t), p, q)
                frame_ms[i] = (time.perf_counter() - frame_start) * 1e3
                writer.send(image)
        finally:
            writer.close()  # waits for ffmpeg, so its CPU time is counted among the children's
            drawer.close()
    return RenderResult(out, len(times), settings.width, settings.height, settings.fps,
                        time.perf_counter() - start, drawer.backend, frame_ms, _children_cpu_s() - children)


def _children_cpu_s() -> float:
    """CPU time [s] of this process's finished child processes (ffmpeg, once closed)."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def render_still(run: Run, out: str | Path, t: float, *, model: mujoco.MjModel | None = None,
                 settings: VideoSettings = VideoSettings()) -> Path:
    """Render the frame at time t [s] to a PNG file.

    Raises:
        ValueError: when t lies outside the flight [fine_t[0], fine_t[-1]].
    """
    from PIL import Image

    start, end = float(run.fine_t[0]), float(run.fine_t[-1])
    if not start <= t <= end:
        raise ValueError(f"--at {t:g} s is outside the flight ({start:g} to {end:g} s); pick a time inside it")
    out = Path(out)
    drawer = FrameRenderer(run, model if model is not None else load_model(DEFAULT_SCENE), settings)
    try:
        pos, quat = interpolate_poses(run, np.array([t]))
        with replaced_atomically(out) as partial:
            Image.fromarray(drawer.frame(float(t), pos[0], quat[0])).save(partial)
    finally:
        drawer.close()
    return out


def render_log(log_path: str | Path, out: str | Path, *, settings: VideoSettings = VideoSettings(),
               progress: bool = True) -> RenderResult:
    """Render the run stored in an MCAP log (with the log's own MJCF) to an MP4 file."""
    log = read_log(log_path)
    return render_run(log.run, out, model=load_render_model(log.model_xml), settings=settings,
                      progress=progress)
