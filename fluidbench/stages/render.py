"""Stage 9: drawing the surface with the OpenGL rasteriser (the report's last step).

An offscreen :class:`Frame` (colour + depth) in the same headless context, a :class:`View` (the
camera as one matrix over domain-local coordinates, where positions live on the GPU), and a
:class:`Renderer` that owns both and adds the particles as points.  The marching-cubes forms
draw the shaded surface into the frame themselves (their output goes straight to the rasteriser,
as in the report); frames are written as PNG, and as a video when imageio-ffmpeg is installed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import moderngl
import numpy as np

from fluidbench import outputs
from fluidbench.errors import InputError, OutputError
from fluidbench.gl import Draw, GpuArray, context, recorder
from fluidbench.limits import MAX_FRAME
from fluidbench.stages import State

if TYPE_CHECKING:
    from fluidbench.scene import Camera, Scene

BACKGROUND = (0.93, 0.94, 0.96, 1.0)
PARTICLE_COLOUR = (0.9, 0.35, 0.2)


class Frame:
    """An offscreen framebuffer: RGBA8 colour and a 24-bit depth buffer."""

    def __init__(self, size: Sequence[int]) -> None:
        width, height = int(size[0]), int(size[1])
        if not (1 <= width <= MAX_FRAME and 1 <= height <= MAX_FRAME):
            raise InputError(f"frame size {width}x{height} is out of range: 1..{MAX_FRAME} "
                             "each")
        ctx = context()
        self.size = (width, height)
        self.colour = ctx.renderbuffer(self.size, 4)
        self.depth = ctx.depth_renderbuffer(self.size)
        self.fbo = ctx.framebuffer([self.colour], self.depth)
        if (record := recorder()) is not None:
            record.frame(self, self.size)

    @property
    def aspect(self) -> float:
        return self.size[0] / self.size[1]

    @contextmanager
    def bound(self) -> Iterator[None]:
        """Draw into this frame with depth testing; the transform-feedback passes need the
        context's small framebuffer bound again afterwards (surfaceless EGL)."""
        ctx = context()
        self.fbo.use()
        ctx.enable_only(moderngl.DEPTH_TEST | moderngl.PROGRAM_POINT_SIZE)
        record = recorder()
        if record is not None:
            record.bind(self, self.size)
        try:
            yield
        finally:
            ctx.enable_only(moderngl.NOTHING)
            ctx.extra["null_fbo"].use()
            if record is not None:
                record.unbind()

    def clear(self, colour: Sequence[float] = BACKGROUND) -> None:
        self.fbo.clear(*colour, depth=1.0)
        if (record := recorder()) is not None:
            record.clear(self, self.size, colour)

    def present(self) -> None:
        """The frame is done: headless, nothing more happens (:meth:`image` reads it); a
        record's ``present`` op, where the page draws it to its canvas."""
        if (record := recorder()) is not None:
            record.present(self, self.size)

    def image(self) -> np.ndarray:
        """(height, width, 3) uint8, top row first."""
        raw = np.frombuffer(self.fbo.read(components=3, alignment=1), dtype=np.uint8)
        return raw.reshape(self.size[1], self.size[0], 3)[::-1].copy()

    def release(self) -> None:
        self.fbo.release()
        self.colour.release()
        self.depth.release()


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    forward = target - eye
    norm = np.linalg.norm(forward)
    if norm == 0:
        raise InputError("camera eye and target coincide")
    forward = forward / norm
    side = np.cross(forward, up)
    if np.linalg.norm(side) < 1e-9:
        raise InputError("camera up is parallel to the viewing direction")
    side /= np.linalg.norm(side)
    true_up = np.cross(side, forward)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = side, true_up, -forward
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def perspective(fov_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    f = 1.0 / math.tan(math.radians(fov_deg) / 2.0)
    proj = np.zeros((4, 4))
    proj[0, 0], proj[1, 1] = f / aspect, f
    proj[2, 2] = (far + near) / (near - far)
    proj[2, 3] = 2.0 * far * near / (near - far)
    proj[3, 2] = -1.0
    return proj


@dataclass(frozen=True)
class View:
    """A camera over coordinates relative to ``origin``: clip = mvp @ (x - origin, 1)."""

    mvp: np.ndarray  # (4, 4), row-major
    eye: np.ndarray  # (3,) relative to origin
    light: np.ndarray  # (3,) direction towards the light

    @classmethod
    def look(cls, eye: Sequence[float], target: Sequence[float], up: Sequence[float],
             fov: float, aspect: float, origin: Sequence[float], radius: float) -> View:
        """``radius``: of a sphere around ``target`` holding the scene, for the depth range."""
        o = np.asarray(origin, dtype=np.float64)
        eye_, target_ = np.asarray(eye, dtype=np.float64) - o, np.asarray(target) - o
        distance = float(np.linalg.norm(eye_ - target_))
        near = max(distance - 2.0 * radius, 1e-3 * max(distance, radius))
        far = distance + 2.0 * radius
        if not far > near:
            raise InputError(f"camera eye {list(eye)} and target {list(target)} are too far "
                             f"apart for a depth range around a scene of radius {radius:g}")
        mvp = perspective(fov, aspect, near, far) @ look_at(eye_, target_, np.asarray(up, float))
        if not np.all(np.isfinite(mvp.astype(np.float32))):
            raise InputError(f"camera eye {list(eye)} and target {list(target)}: the view "
                             "matrix is not finite in float32")
        # key light over the viewer's shoulder
        to_eye = (eye_ - target_) / max(distance, 1e-12)
        light = to_eye + np.asarray(up, dtype=np.float64) * 0.8
        return cls(mvp, eye_, light / np.linalg.norm(light))

    @classmethod
    def of_camera(cls, camera: Camera, scene: Scene, aspect: float | None = None) -> View:
        radius = 0.5 * float(np.linalg.norm(scene.domain.extent))
        return cls.look(camera.eye, camera.target, camera.up, camera.fov,
                        aspect or camera.size[0] / camera.size[1], scene.domain.min, radius)

    @classmethod
    def of_box(cls, lo: Sequence[float], hi: Sequence[float], aspect: float,
               origin: Sequence[float]) -> View:
        """The scenes' default camera framing a box: above and in front of one corner."""
        lo_, hi_ = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        centre, radius = 0.5 * (lo_ + hi_), float(np.linalg.norm(hi_ - lo_))
        eye = centre + radius * np.array([0.9, 0.6, 1.3])
        return cls.look(eye, centre, (0.0, 1.0, 0.0), 40.0, aspect, origin, 0.5 * radius)


class Renderer:
    """The frame of a scene (its camera's view) and the particles drawn into it as points: the
    render stage (``run`` draws ``state.position``'s particles when the camera asks for them;
    the marching-cubes forms draw the surface into the same frame)."""

    def __init__(self, scene: Scene, size: Sequence[int] | None = None,
                 eye: Sequence[float] | None = None, target: Sequence[float] | None = None,
                 particles: bool | None = None) -> None:
        cam = scene.camera
        self.frame = Frame(size or cam.size)
        camera = dataclasses.replace(
            cam, eye=tuple(eye or cam.eye), target=tuple(target or cam.target),
            size=self.frame.size, particles=cam.particles if particles is None else particles)
        self.camera = camera
        self.view = View.of_camera(camera, scene, self.frame.aspect)
        self.particles = camera.particles
        # a particle drawn as large on screen as its spacing: projected size f * d / w pixels
        f = 1.0 / math.tan(math.radians(camera.fov) / 2.0)
        self.point_size = 0.5 * self.frame.size[1] * f * scene.spacing
        self.points = Draw("particles")

    def clear(self) -> None:
        with self.frame.bound():
            self.frame.clear()

    def run(self, state: State) -> None:
        if self.particles:
            self.draw_particles(state.position.front, state.n)

    def draw_particles(self, position: GpuArray, n: int) -> None:
        with self.frame.bound():
            self.points.draw(moderngl.POINTS, n, {"u_position": position}, u_mvp=self.view.mvp,
                             u_point_size=self.point_size, u_colour=PARTICLE_COLOUR)

    def image(self) -> np.ndarray:
        return self.frame.image()

    def release(self) -> None:
        self.frame.release()
        self.points.release()


def save_png(image: np.ndarray, path: str | Path) -> None:
    """A frame as PNG, written whole or not at all."""
    from PIL import Image

    with outputs.atomic(path) as handle:
        Image.fromarray(image).save(handle, format="png")


class VideoWriter:
    """An mp4 written whole or not at all: frames go to a temporary file beside the target
    (imageio-ffmpeg), which :meth:`finish` checks and renames; :meth:`abort` removes it."""

    def __init__(self, path: str | Path, fps: int = 30) -> None:
        try:
            import imageio.v2 as imageio
            import imageio_ffmpeg  # noqa: F401
        except ImportError as exc:
            raise InputError(f"--video {path}: needs imageio-ffmpeg (pip install "
                             "'fluidbench[video]')") from exc
        self.path = Path(path)
        self.part = self.path.with_name(f".{self.path.stem}.part{self.path.suffix}")
        self.frames = 0
        self.done = False
        try:
            self.writer = imageio.get_writer(str(self.part), fps=fps, macro_block_size=1)
        except Exception as exc:  # imageio raises what its plugin raises
            raise OutputError(f"--video {path}: cannot start ffmpeg ({exc})") from exc

    def append(self, image: np.ndarray) -> None:
        try:
            self.writer.append_data(image)
        except Exception as exc:  # a broken pipe, an encoder that refuses the frame
            raise OutputError(f"--video {self.path}: ffmpeg failed on frame {self.frames} "
                              f"({str(exc).splitlines()[0] if str(exc) else exc})") from exc
        self.frames += 1

    def finish(self) -> None:
        try:
            self.writer.close()
        except Exception as exc:
            raise OutputError(f"--video {self.path}: ffmpeg failed ({exc})") from exc
        if not self.part.exists() or self.part.stat().st_size == 0:
            raise OutputError(f"--video {self.path}: ffmpeg wrote nothing")
        os.replace(self.part, self.path)
        outputs.written.append(self.path)
        self.done = True

    def abort(self) -> None:
        """Remove a video that was not finished (nothing of a failed one is left)."""
        if self.done:
            return
        with contextlib.suppress(Exception):
            self.writer.close()
        with contextlib.suppress(OSError):
            self.part.unlink()


def video_writer(path: str | Path, fps: int = 30) -> VideoWriter:
    """An mp4 writer; InputError naming the extra when imageio-ffmpeg is missing."""
    return VideoWriter(path, fps)
