"""Choosing MuJoCo's offscreen OpenGL backend: EGL (a GPU, or Mesa llvmpipe on a CPU), else OSMesa.

MuJoCo reads ``MUJOCO_GL`` when ``mujoco`` is imported, and PyOpenGL fixes its platform the
first time it is imported; a backend whose system library is missing fails inside that import
(often as an AttributeError), and one process cannot try another afterwards. So each candidate
is probed in a short subprocess (it creates a real MuJoCo rendering context), and the current
process is switched to the first that works:

- if ``mujoco`` is not imported yet, ``MUJOCO_GL`` is simply set;
- if it is (``import quadsim`` imports it for the physics) and no GL backend was loaded yet
  (with ``MUJOCO_GL`` unset mujoco only prepares GLFW, which does not import PyOpenGL), mujoco's
  small GL-context module is re-imported under the new setting;
- otherwise the process is committed to another backend, and the error says to set
  ``MUJOCO_GL`` before starting Python.

A ``MUJOCO_GL`` set by the user is respected (it is probed too, so a broken one gets the same
clear message). Physics-only code never calls this module and needs no GL at all.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys

from quadsim.errors import QuadsimError

CANDIDATES = ("egl", "osmesa")
#: Debian packages each backend needs (Mesa's llvmpipe renders without a GPU).
DEBIAN_PACKAGES = {
    "egl": ("libegl1", "libopengl0", "libgl1-mesa-dri"),
    "osmesa": ("libosmesa6",),
}
PROBE_TIMEOUT_S = 60.0

# Creates a MuJoCo rendering context and draws one tiny frame: the real test of a backend.
_PROBE = """
import mujoco
model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
data = mujoco.MjData(model)
with mujoco.Renderer(model, 16, 16) as renderer:
    renderer.update_scene(data)
    renderer.render()
"""

_chosen: str | None = None


class GLUnavailable(QuadsimError):
    """No offscreen OpenGL backend works on this machine."""


def probe(backend: str) -> str | None:
    """Try ``backend`` in a subprocess; None when it renders, else the last line of its error."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE], check=False, env=env,
                              capture_output=True, text=True, timeout=PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return f"timed out after {PROBE_TIMEOUT_S:.0f} s"
    if proc.returncode == 0:
        return None
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit status {proc.returncode}"


def install_hint() -> str:
    """The exact Debian/Ubuntu packages to install for offscreen rendering, as one sentence."""
    egl = " ".join(DEBIAN_PACKAGES["egl"])
    return (f"install EGL with Mesa (Debian/Ubuntu: sudo apt-get install -y {egl}) or OSMesa "
            f"(sudo apt-get install -y {DEBIAN_PACKAGES['osmesa'][0]})")


def choose() -> str:
    """The backend to use: MUJOCO_GL if set (and working), else the first working candidate.

    Raises:
        GLUnavailable: nothing renders; the message names the packages to install.
    """
    global _chosen
    if _chosen is not None:
        return _chosen
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    candidates = (requested,) if requested else CANDIDATES
    failures = []
    for backend in candidates:
        error = probe(backend)
        if error is None:
            _chosen = backend
            return backend
        failures.append(f"{backend}: {error}")
    where = f"MUJOCO_GL={requested} does not work" if requested else "no offscreen OpenGL backend works"
    hint = install_hint()
    if requested in DEBIAN_PACKAGES:
        hint = f"install {' '.join(DEBIAN_PACKAGES[requested])} (Debian/Ubuntu apt-get), or unset MUJOCO_GL"
    raise GLUnavailable(f"cannot render: {where} ({'; '.join(failures)}); {hint}")


def configure() -> str:
    """Make this process render with :func:`choose`'s backend; returns the backend's name.

    Raises:
        GLUnavailable: no backend works, or this process already committed to another one.
    """
    backend = choose()
    if "mujoco" not in sys.modules:
        os.environ["MUJOCO_GL"] = backend
        return backend
    from mujoco.rendering.classic import gl_context

    current = getattr(gl_context, "_MUJOCO_GL", None)
    if current == backend:
        return backend
    if "OpenGL" in sys.modules:
        raise GLUnavailable(
            f"this process already loaded OpenGL for MUJOCO_GL={current or '(unset)'}; start it with "
            f"MUJOCO_GL={backend} set (e.g. MUJOCO_GL={backend} quadsim render ...)")
    # Safe only because PyOpenGL is not loaded yet: its platform is then still free to choose.
    os.environ["MUJOCO_GL"] = backend
    importlib.reload(gl_context)
    import mujoco

    mujoco.GLContext = gl_context.GLContext  # mujoco re-exports it; Renderer reads the module's
    return backend
