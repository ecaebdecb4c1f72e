"""mp4 videos of evaluation episodes: one segment per controller, concatenated into one file.

* :class:`VideoRecorder` — keeps the MuJoCo joint coordinates of one env of a
  :class:`kresl_warp.sim.World` every few control steps (host copies, nothing rendered yet);
* :func:`write_video` — renders each recorder's frames offscreen with MuJoCo's OpenGL renderer on
  the solver's single-world template model (camera following the trunk, targets as coloured
  posts, the segment's caption on top) and encodes all segments into one mp4.

Offscreen OpenGL: MuJoCo reads ``MUJOCO_GL`` when ``mujoco`` is first imported, which Newton does
before this module is loaded. Importing this module therefore sets ``MUJOCO_GL`` only where the
user has not (``egl`` with an NVIDIA driver, else ``osmesa`` where libOSMesa exists, else
``egl``), and :func:`write_video` creates the GL context itself from ``MUJOCO_GL`` at render time,
so the choice holds however early ``mujoco`` was imported. CPU machines: ``apt-get install
libosmesa6`` (or a Mesa libEGL).

mp4 encoding: ``imageio`` with ``imageio-ffmpeg`` (H.264), else OpenCV's ``mp4v`` writer
(``pip install kresl[video]`` installs the former). :func:`check_video_support` tells up front
whether both GL and a writer work.

Runs: ``kresl eval --terrain seesaw --video runs/eval/seesaw.mp4``
"""

from __future__ import annotations

import copy
import ctypes.util
import importlib
import os
import platform
import sys
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path


def _default_gl() -> str | None:
    """Headless GL backend for MuJoCo on this machine (Linux only): ``egl`` with an NVIDIA driver,
    else ``osmesa`` where libOSMesa exists, else ``egl`` where libEGL exists, else None."""
    if platform.system() != "Linux":
        return None
    egl = ctypes.util.find_library("EGL") is not None
    if egl and os.path.exists("/proc/driver/nvidia/version"):
        return "egl"
    if ctypes.util.find_library("OSMesa") is not None:
        return "osmesa"
    return "egl" if egl else None


if "MUJOCO_GL" not in os.environ and (_gl := _default_gl()) is not None:
    os.environ["MUJOCO_GL"] = _gl  # before mujoco's first import, where this module comes first

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

CAMERA_DISTANCE = 1.8
"""Camera distance from the trunk [m]."""
CAMERA_AZIMUTH = 45.0
"""Camera azimuth [deg]: 45 looks along +x+y, i.e. from behind the robot's right side."""
CAMERA_ELEVATION = -20.0
"""Camera elevation [deg] (negative: looking down)."""
SUN_DIR = np.array([0.3, 0.2, -1.0])
"""Direction of the shadow-casting light (normalised when used)."""
TARGET_RADIUS = 0.03
"""Radius of a target post [m]."""
TARGET_HEIGHT = 0.5
"""Height of a target post above the ground [m]."""
TARGET_RGBA = ((0.95, 0.55, 0.1, 0.9), (0.2, 0.8, 0.3, 0.9), (0.25, 0.5, 0.95, 0.9), (0.85, 0.25, 0.75, 0.9))
"""Colours of targets 0, 1, 2, ... (cycled)."""
ACTIVE_RGBA = (0.1, 0.95, 0.2, 1.0)
"""Colour of the active target when :meth:`VideoRecorder.capture` is told which one it is."""
IDLE_RGBA = (0.6, 0.6, 0.6, 0.6)
"""Colour of the other targets when an active one is given."""
SEGMENT_RGB = ((0.85, 0.35, 0.1), (0.15, 0.45, 0.85), (0.2, 0.65, 0.3), (0.6, 0.3, 0.7))
"""Caption-bar colours of segments 0, 1, 2, ... (cycled)."""
PIP_HINT = "pip install kresl[video]"


# -------------------------------------------------------------------------------- recording
@dataclass(frozen=True)
class Frame:
    """One kept instant of one env."""

    step: int
    """Control step after which it was kept."""
    time: float
    """Simulated time at the end of that step [s]."""
    qpos: np.ndarray
    """MuJoCo joint coordinates of the env (free joint: position, quaternion wxyz; then the legs
    and any moving terrain parts). Shape: (nq,)."""
    targets: np.ndarray
    """Foot points of the target posts, world [m]. Shape: (K, 3), K may be 0."""
    active: int | None
    """Index of the highlighted target, or None for all in their own colours."""
    label: str
    """On-screen text of the frame."""


class VideoRecorder:
    """Records one env of a :class:`kresl_warp.sim.World` for a video.

    Keeps a :class:`Frame` every ``round(1 / (fps * control_dt))`` control steps; holds the
    solver's (host) MuJoCo model and the device ``qpos`` array, not the World. Render the frames
    with :func:`write_video` at the same ``fps`` for real-time playback.
    """

    def __init__(self, world, env: int = 0, fps: int = 25):
        if not 0 <= env < world.num_envs:
            raise ValueError(f"env must be in [0, {world.num_envs}), got {env}")
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.env = env
        self.fps = fps
        self.control_dt = float(world.cfg.control_dt)
        self.stride = max(1, round(1.0 / (fps * self.control_dt)))
        """Control steps between kept frames."""
        self.model: mujoco.MjModel = world.solver.mj_model
        """MuJoCo model of one world (robot + terrain), which MuJoCo-Warp replicates."""
        self._qpos = world.mjw_data.qpos  # (num_worlds, nq), MuJoCo order
        self._terrain = getattr(world, "terrain", None)
        self._frames: list[Frame] = []

    def capture(self, step: int, targets_xy: np.ndarray | None = None, label: str = "",
                active: int | None = None) -> None:
        """Call after every control step ``step`` (0, 1, 2, ...); keeps every ``stride``-th.

        Args:
            step: index of the control step just taken.
            targets_xy: target points to draw, world xy [m]. Shape: (K, 2) or (2,).
            label: on-screen text of the frame.
            active: index of the target to highlight (the others grey), or None.
        """
        if step % self.stride:
            return
        qpos = self._qpos[self.env].numpy().copy()  # one row; numpy() aliases on CPU
        self._frames.append(Frame(step=step, time=(step + 1) * self.control_dt, qpos=qpos,
                                  targets=self._target_feet(targets_xy), active=active, label=label))

    @property
    def frames(self) -> list[Frame]:
        """The kept frames, oldest first (a copy of the list)."""
        return list(self._frames)

    def _target_feet(self, targets_xy: np.ndarray | None) -> np.ndarray:
        """Targets on the ground: xy (K, 2) -> (K, 3) with the terrain's rest height."""
        if targets_xy is None:
            return np.zeros((0, 3))
        xy = np.asarray(targets_xy, dtype=np.float64)
        if xy.ndim == 1:
            xy = xy[None]
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"targets_xy must have shape (K, 2), got {np.shape(targets_xy)}")
        z = np.zeros(len(xy)) if self._terrain is None or not len(xy) else self._terrain.height_at(xy)
        return np.column_stack([xy, z])


# -------------------------------------------------------------------------------- rendering
def _gl_context_class():
    """MuJoCo's GL context class for ``MUJOCO_GL`` (egl, osmesa, or mujoco's own choice)."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    if backend not in ("egl", "osmesa"):
        cls = getattr(mujoco, "GLContext", None)
        headless = platform.system() == "Linux" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        if cls is None or headless:  # GLFW without a display crashes in MjrContext
            raise RuntimeError(f"no offscreen GL for MUJOCO_GL={backend or 'unset'!r} on this machine; set "
                               "MUJOCO_GL=egl (GPU) or MUJOCO_GL=osmesa (CPU, apt-get install libosmesa6)")
        return cls
    try:
        return _import_in_thread(f"mujoco.{backend}").GLContext
    except Exception as exc:  # noqa: BLE001 - missing libEGL/libOSMesa, PyOpenGL platform clash
        raise RuntimeError(f"MuJoCo offscreen GL ({backend}) is unavailable: {exc}; on a CPU machine "
                           "install libOSMesa (apt-get install libosmesa6) and set MUJOCO_GL=osmesa") from exc


def _import_in_thread(name: str):
    """Import module ``name`` from a short-lived thread and return it.

    PyOpenGL keeps the traceback of its failed optional import (``OpenGL_accelerate``), and with
    it every frame of the stack that first imported it (their locals included) until exit; a
    thread's stack is tiny, whereas ours would hold the GL context (freed again at interpreter
    shutdown, which prints an error) and whatever :func:`write_video` holds.
    """
    if name in sys.modules:
        return sys.modules[name]
    box: dict = {}

    def load() -> None:
        try:
            box["module"] = importlib.import_module(name)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            box["error"] = exc

    t = threading.Thread(target=load, name=f"import {name}", daemon=True)
    t.start()
    t.join()
    if "error" in box:
        raise box["error"]
    return box["module"]


def _open_gl(width: int, height: int):
    """A current offscreen GL context of at least (width, height) pixels."""
    cls = _gl_context_class()
    try:
        gl = cls(width, height)
        gl.make_current()
    except Exception as exc:  # noqa: BLE001 - no display, no GPU, driver errors
        backend = os.environ.get("MUJOCO_GL", "") or "default"
        raise RuntimeError(f"cannot create an offscreen GL context (MUJOCO_GL={backend}): {exc}") from exc
    return gl


def trunk_body(model: mujoco.MjModel) -> int:
    """Id of the body the camera follows: the one named ``trunk`` (or ``..._trunk``, ``.../trunk``),
    else the first body with a free joint."""
    for b in range(model.nbody):
        name = model.body(b).name
        if name == "trunk" or name.endswith(("_trunk", "/trunk")):
            return b
    free = np.nonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)[0]
    if not len(free):
        raise ValueError("the model has no trunk body and no free joint to follow")
    return int(model.jnt_bodyid[free[0]])


def _font_scale(height: int) -> int:
    """MuJoCo font scale [%] readable at an image ``height`` [px]."""
    return 100 if height < 400 else 150 if height < 800 else 200


class FrameRenderer:
    """Offscreen renderer of :class:`Frame` s of one model: RGB images (height, width, 3) uint8.

    Use as a context manager (frees the GL context). Mirrors ``mujoco.Renderer`` but creates its
    GL context from ``MUJOCO_GL`` at construction (see the module docstring).
    """

    def __init__(self, model: mujoco.MjModel, width: int = 640, height: int = 480, max_targets: int = 64):
        self.model = model = _render_model(model, width, height)
        self.width, self.height = width, height
        self.data = mujoco.MjData(model)
        self.trunk = trunk_body(model)
        self.scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 2 * max_targets + 100)
        self.option = mujoco.MjvOption()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance = CAMERA_DISTANCE
        self.camera.azimuth = CAMERA_AZIMUTH
        self.camera.elevation = CAMERA_ELEVATION
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self._gl = _open_gl(width, height)
        self._ctx = None
        try:
            self._ctx = mujoco.MjrContext(model, _font_scale(height))
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        except BaseException:
            self.close()
            raise

    def render(self, frame: Frame, caption: str = "", caption_rgb=SEGMENT_RGB[0],
               lookat: np.ndarray | None = None) -> np.ndarray:
        """One frame: the robot at ``frame.qpos``, its targets, ``caption`` on a coloured bar at the
        top, the frame's label and time at the bottom.

        Args:
            frame: what to show (its ``qpos`` must fit this model).
            caption: text on the top bar (the segment's name).
            caption_rgb: colour of the top bar, components in [0, 1]. Shape: (3,).
            lookat: camera target, world [m] (default: the trunk). Shape: (3,).
        Returns:
            the image, RGB. Shape: (height, width, 3), uint8.
        """
        if self._ctx is None:
            raise RuntimeError("render after close")
        if frame.qpos.shape != (self.model.nq,):
            raise ValueError(f"frame qpos has shape {frame.qpos.shape}, the model needs ({self.model.nq},)")
        self.data.qpos[:] = frame.qpos
        mujoco.mj_forward(self.model, self.data)
        self.camera.lookat[:] = self.data.xpos[self.trunk] if lookat is None else lookat
        mujoco.mjv_updateScene(self.model, self.data, self.option, None, self.camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        self._add_sun()
        self._add_targets(frame.targets, frame.active)
        self._gl.make_current()
        mujoco.mjr_render(self.rect, self.scene, self._ctx)
        self._overlay(frame, caption, caption_rgb)
        rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(rgb, None, self.rect, self._ctx)
        return np.flipud(rgb).copy()  # OpenGL rows run bottom-up

    def _add_sun(self) -> None:
        """Append a directional, shadow-casting light above the camera target to the scene."""
        if self.scene.nlight >= len(self.scene.lights):
            return
        sun = self.scene.lights[self.scene.nlight]
        sun.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
        sun.dir[:] = SUN_DIR / np.linalg.norm(SUN_DIR)
        sun.pos[:] = self.camera.lookat + [0.0, 0.0, 3.0]
        sun.ambient[:] = 0.2
        sun.diffuse[:] = 0.6
        sun.specular[:] = 0.2
        sun.castshadow = True
        sun.headlight = False
        self.scene.nlight += 1

    def _add_targets(self, feet: np.ndarray, active: int | None) -> None:
        """Append a post (cylinder + ball on top) per target to the scene. ``feet``: (K, 3)."""
        eye = np.eye(3).ravel()
        for k, foot in enumerate(feet):
            if active is None:
                rgba = TARGET_RGBA[k % len(TARGET_RGBA)]
            else:
                rgba = ACTIVE_RGBA if k == active else IDLE_RGBA
            half = 0.5 * TARGET_HEIGHT
            self._add_geom(mujoco.mjtGeom.mjGEOM_CYLINDER, [TARGET_RADIUS, half, 0.0], foot + [0, 0, half], eye, rgba)
            self._add_geom(mujoco.mjtGeom.mjGEOM_SPHERE, [2 * TARGET_RADIUS, 0, 0], foot + [0, 0, TARGET_HEIGHT],
                           eye, rgba)

    def _add_geom(self, kind, size, pos, mat, rgba) -> None:
        """Append one decorative geom to the scene (dropped when the scene is full)."""
        if self.scene.ngeom >= self.scene.maxgeom:
            return
        g = self.scene.geoms[self.scene.ngeom]
        mujoco.mjv_initGeom(g, kind, np.asarray(size, np.float64), np.asarray(pos, np.float64),
                            np.asarray(mat, np.float64), np.asarray(rgba, np.float32))
        g.category = mujoco.mjtCatBit.mjCAT_DECOR
        self.scene.ngeom += 1

    def _overlay(self, frame: Frame, caption: str, rgb) -> None:
        """Caption bar at the top; label (bottom left) and time (bottom right)."""
        bar = max(12, self.height // 14)
        top = mujoco.MjrRect(0, self.height - bar, self.width, bar)
        mujoco.mjr_rectangle(top, float(rgb[0]), float(rgb[1]), float(rgb[2]), 0.85)
        if caption:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_BIG, mujoco.mjtGridPos.mjGRID_TOPLEFT, self.rect,
                               caption, "", self._ctx)
        if frame.label:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, self.rect,
                               frame.label, "", self._ctx)
        mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_BOTTOMRIGHT, self.rect,
                           f"t = {frame.time:6.2f} s", "", self._ctx)

    def close(self) -> None:
        """Free the MuJoCo render context and the GL context (idempotent)."""
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> FrameRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _render_model(model: mujoco.MjModel, width: int, height: int) -> mujoco.MjModel:
    """A copy of ``model`` for rendering (the solver's model stays untouched): an offscreen
    framebuffer of at least (width, height), a brighter headlight."""
    m = copy.deepcopy(model)
    m.vis.global_.offwidth = max(width, m.vis.global_.offwidth)
    m.vis.global_.offheight = max(height, m.vis.global_.offheight)
    m.vis.quality.shadowsize = min(m.vis.quality.shadowsize, 2048)
    m.vis.headlight.ambient[:] = 0.25
    m.vis.headlight.diffuse[:] = 0.45
    m.vis.headlight.specular[:] = 0.1
    return m


# -------------------------------------------------------------------------------- encoding
class _ImageioWriter:
    """H.264 mp4 through imageio's ffmpeg plugin (imageio-ffmpeg)."""

    def __init__(self, path: Path, width: int, height: int, fps: int):
        import imageio.v2 as iio

        self._w = iio.get_writer(str(path), format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                 pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error")

    def append(self, rgb: np.ndarray) -> None:
        self._w.append_data(rgb)

    def close(self) -> None:
        self._w.close()


class _OpenCVWriter:
    """MPEG-4 part 2 mp4 through OpenCV (fourcc ``mp4v``)."""

    def __init__(self, path: Path, width: int, height: int, fps: int):
        import cv2

        self._cv2 = cv2
        self._w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (width, height))
        if not self._w.isOpened():
            raise RuntimeError(f"OpenCV cannot write an mp4 ({path}); {PIP_HINT}")

    def append(self, rgb: np.ndarray) -> None:
        self._w.write(self._cv2.cvtColor(rgb, self._cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        self._w.release()


def mp4_writer_name() -> str:
    """The mp4 writer :func:`write_video` uses: ``"imageio"`` (imageio + imageio-ffmpeg) or
    ``"opencv"``; raises RuntimeError when neither is installed."""
    try:
        import imageio.v2  # noqa: F401
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
        return "imageio"
    except Exception:  # noqa: BLE001 - missing package or ffmpeg binary
        pass
    try:
        import cv2  # noqa: F401

        return "opencv"
    except ImportError:
        pass
    raise RuntimeError(f"writing mp4 needs imageio + imageio-ffmpeg (or opencv-python); {PIP_HINT}")


_WRITERS = {"imageio": _ImageioWriter, "opencv": _OpenCVWriter}


_PROBE_XML = '<mujoco><worldbody><body name="trunk"><freejoint/><geom size="0.1"/></body></worldbody></mujoco>'
"""A one-body model for :func:`check_video_support`."""


def check_video_support() -> None:
    """Raise RuntimeError (one readable line) unless an mp4 writer exists and a small scene renders
    offscreen; call before a long evaluation so that ``--video`` fails early."""
    mp4_writer_name()
    model = mujoco.MjModel.from_xml_string(_PROBE_XML)
    frame = Frame(step=0, time=0.0, qpos=model.qpos0.copy(), targets=np.zeros((1, 3)), active=None, label="")
    try:
        with FrameRenderer(model, 16, 16, max_targets=1) as r:
            r.render(frame, "probe")
    except RuntimeError:
        raise
    except Exception as exc:  # noqa: BLE001 - GL driver errors surface as many types
        raise RuntimeError(f"offscreen rendering failed (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')}): {exc}") from exc


# -------------------------------------------------------------------------------- the video
def write_video(path, segments: list[tuple[str, VideoRecorder]], width: int = 640, height: int = 480,
                fps: int = 25, writer: str | None = None) -> Path:
    """Render every recorder's frames, captioned with the segment's name, one segment after the
    other, into one mp4 at ``path``.

    The video goes to a temp file in the same folder, renamed onto ``path`` when complete: an error
    leaves no partial file (and an existing ``path`` untouched).

    Args:
        path: the ``.mp4`` to write (folders are created).
        segments: (caption, recorder) in playing order; each recorder needs at least one frame.
        width, height: image size [px], even.
        fps: frame rate; the recorders' ``fps`` for real-time playback.
        writer: ``"imageio"`` or ``"opencv"`` (default: the first installed, see :func:`mp4_writer_name`).
    Returns:
        ``path`` as a Path.
    Raises:
        ValueError: bad path, size, fps or segments. RuntimeError: no mp4 writer or offscreen GL.
    """
    path = Path(path)
    _check_request(path, segments, width, height, fps)
    name = writer or mp4_writer_name()
    if name not in _WRITERS:
        raise ValueError(f"writer must be one of {sorted(_WRITERS)}, got {name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp.mp4")
    out = None
    try:
        out = _WRITERS[name](tmp, width, height, fps)
        for i, (caption, rec) in enumerate(segments):
            frames = rec.frames
            k = max((len(f.targets) for f in frames), default=0)
            with FrameRenderer(rec.model, width, height, max_targets=k) as r:
                for f in frames:
                    out.append(r.render(f, caption, SEGMENT_RGB[i % len(SEGMENT_RGB)]))
        out.close()
        out = None
        os.replace(tmp, path)
    except BaseException:
        if out is not None:
            try:
                out.close()
            except Exception:  # noqa: BLE001 - the first error is the one to report
                pass
        tmp.unlink(missing_ok=True)
        raise
    return path


def _check_request(path: Path, segments, width: int, height: int, fps: int) -> None:
    """Validate :func:`write_video`'s arguments before anything is rendered."""
    if path.suffix.lower() != ".mp4":
        raise ValueError(f"the video must be an .mp4 file, got {path}")
    if width <= 0 or height <= 0 or width % 2 or height % 2:
        raise ValueError(f"width and height must be positive and even, got {width} x {height}")
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    if not segments:
        raise ValueError("no segments to render")
    for caption, rec in segments:
        frames = rec.frames
        if not frames:
            raise ValueError(f"segment {caption!r} has no frames")
        nq = rec.model.nq
        bad = [f.step for f in frames if np.shape(f.qpos) != (nq,)]
        if bad:
            raise ValueError(f"segment {caption!r}: the frame of step {bad[0]} does not have the model's {nq} "
                             "joint coordinates")
