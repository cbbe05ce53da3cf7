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
EDGE_COLOUR = (0.25, 0.27, 0.3)
FLOOR_COLOUR = (0.78, 0.8, 0.82)
#: What particles can be coloured by: the uniform the shader switches on, and the unit.
COLOUR_BY = {"speed": (1, "m/s"), "density": (2, "kg/m^3"), "pressure": (3, "Pa")}
#: How to install what a video needs (the README says the same).
VIDEO_HINT = "pip install 'fluidbench[video]' (in a checkout: pip install -e '.[video]')"
#: The colour map's entries: the shader looks colours up in it, the colour bar draws it.
COLOUR_MAP_SIZE = 256


def colour_map() -> np.ndarray:
    """(COLOUR_MAP_SIZE, 3) float colours from low to high (matplotlib's viridis)."""
    from matplotlib import colormaps

    return colormaps["viridis"](np.linspace(0.0, 1.0, COLOUR_MAP_SIZE))[:, :3]


def colour_range(scene: Scene, quantity: str) -> tuple[float, float]:
    """A fixed range for a quantity, from the scene alone, so every frame of a run (and its
    video) maps a value to the same colour: speed 0 .. sqrt(2 g H) (a fall through the
    domain's height along gravity), density rho0 -+ 2 %, pressure 0 .. rho0 g H."""
    g = float(np.linalg.norm(scene.sph.gravity))
    axis = int(np.argmax(np.abs(scene.sph.gravity))) if g > 0 else 1
    height = float(scene.domain.extent[axis])
    rho0 = scene.sph.rest_density
    if quantity == "speed":
        return 0.0, max(math.sqrt(2.0 * g * height), 1e-6)
    if quantity == "density":
        return 0.98 * rho0, 1.02 * rho0
    return 0.0, max(rho0 * g * height, 1e-6)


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
                 particles: bool | None = None, colour_by: str | None = None,
                 colour_range: tuple[float, float] | None = None, tank: bool = True) -> None:
        """``colour_by``: colour the particles by speed, density or pressure over
        ``colour_range`` (default :func:`colour_range`); ``tank``: draw the domain's edges and
        its floor (the face gravity points to)."""
        if colour_by is not None and colour_by not in COLOUR_BY:
            raise InputError(f"colour by {colour_by!r}: must be one of {', '.join(COLOUR_BY)}")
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
        self.points = Draw("particles", {"COLOUR_MAP_SIZE": COLOUR_MAP_SIZE})
        self.colour_by = colour_by
        self.range = (colour_range or _default_range(scene, colour_by)) if colour_by else None
        self.map = GpuArray(COLOUR_MAP_SIZE, 4)
        self.map.upload(np.concatenate([colour_map(), np.ones((COLOUR_MAP_SIZE, 1))], axis=1))
        self.tank = Tank(scene) if tank else None

    def clear(self) -> None:
        with self.frame.bound():
            self.frame.clear()

    def run(self, state: State) -> None:
        """The render stage: the tank, and the particles when asked for."""
        if self.tank is not None:
            self.tank.draw(self.frame, self.view)
        if self.particles:
            self.draw_particles(state)

    def draw_particles(self, state: State) -> None:
        colour_by = COLOUR_BY[self.colour_by][0] if self.colour_by else 0
        with self.frame.bound():
            self.points.draw(moderngl.POINTS, state.n, {
                "u_position": state.position.front, "u_velocity": state.velocity.front,
                "u_density": state.density, "u_colour_map": self.map},
                u_mvp=self.view.mvp, u_point_size=self.point_size, u_colour=PARTICLE_COLOUR,
                u_colour_by=colour_by, u_range=self.range or (0.0, 1.0))

    def image(self) -> np.ndarray:
        return self.frame.image()

    def release(self) -> None:
        self.frame.release()
        self.points.release()
        self.map.release()
        if self.tank is not None:
            self.tank.release()


def _default_range(scene: Scene, quantity: str | None) -> tuple[float, float] | None:
    return colour_range(scene, quantity) if quantity else None


class Tank:
    """The domain drawn around the fluid: its twelve edges as lines and its floor, the face
    gravity points to, as a checkered quad a little below the fluid's lowest possible place
    (so the fluid resting on it is never hidden by it)."""

    def __init__(self, scene: Scene) -> None:
        extent = scene.domain.extent
        corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)],
                           dtype=np.float64) * extent
        pairs = [(a, b) for a in range(8) for b in range(a + 1, 8)
                 if bin(a ^ b).count("1") == 1]  # corners one axis apart: the 12 edges
        self.edges = _points([corners[i] for pair in pairs for i in pair])
        g = np.asarray(scene.sph.gravity, dtype=np.float64)
        axis = int(np.argmax(np.abs(g))) if np.any(g) else 1
        side = extent[axis] if g[axis] > 0 else 0.0
        others = [a for a in range(3) if a != axis]
        quad = []
        for u, v in ((0, 0), (1, 0), (1, 1), (0, 0), (1, 1), (0, 1)):
            p = np.zeros(3)
            p[axis] = side - (1e-3 if side == 0.0 else -1e-3) * extent[axis]
            p[others[0]], p[others[1]] = u * extent[others[0]], v * extent[others[1]]
            quad.append(p)
        self.floor = _points(quad)
        self.axes = tuple(tuple(float(a == k) for k in range(3)) for a in others)
        self.tile = float(np.max(extent)) / 10.0
        self.program = Draw("tank")

    def draw(self, frame: Frame, view: View) -> None:
        with frame.bound():
            self.program.draw(moderngl.TRIANGLES, 6, {"u_corner": self.floor}, u_mvp=view.mvp,
                              u_colour=FLOOR_COLOUR, u_tile=self.tile, u_axis_a=self.axes[0],
                              u_axis_b=self.axes[1])
            self.program.draw(moderngl.LINES, 24, {"u_corner": self.edges}, u_mvp=view.mvp,
                              u_colour=EDGE_COLOUR, u_tile=0.0, u_axis_a=self.axes[0],
                              u_axis_b=self.axes[1])

    def release(self) -> None:
        self.program.release()
        self.edges.release()
        self.floor.release()


def _points(points: Sequence[np.ndarray]) -> GpuArray:
    array = GpuArray(len(points), 4)
    values = np.zeros((len(points), 4))
    values[:, :3] = np.asarray(points)
    array.upload(values)
    return array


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
            raise InputError(f"--video {path}: needs imageio-ffmpeg: {VIDEO_HINT}") from exc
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


def annotate(image: np.ndarray, text: str | None = None,
             colour_bar: tuple[str, float, float] | None = None) -> np.ndarray:
    """A read-back frame with a line of text in its top-left corner and a colour bar (a
    label, the values at its two ends) at its right edge, drawn on the host after the frame
    is timed: neither is part of the pipeline a phone would run."""
    if text is None and colour_bar is None:
        return image
    from PIL import Image, ImageDraw

    picture = Image.fromarray(image)
    draw = ImageDraw.Draw(picture)
    ink = (30, 32, 36)
    if text is not None:
        draw.text((6, 4), text, fill=ink)
    if colour_bar is not None:
        label, low, high = colour_bar
        width, height = picture.size
        top, bottom = int(0.15 * height), int(0.85 * height)
        left = width - max(8, width // 40) - 6
        colours = (colour_map() * 255).round().astype(np.uint8)
        for y in range(top, bottom):
            t = (bottom - 1 - y) / max(1, bottom - 1 - top)
            draw.line([(left, y), (width - 7, y)],
                      fill=tuple(int(c) for c in colours[round(t * (COLOUR_MAP_SIZE - 1))]))
        for value, y in ((high, top), (low, bottom)):
            words = f"{value:.4g}"
            x = left - 4 - draw.textlength(words)
            draw.text((x, y - 6), words, fill=ink)
        draw.text((max(0, left - draw.textlength(label) - 4), top - 18), label, fill=ink)
    return np.asarray(picture).copy()
