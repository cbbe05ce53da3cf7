"""Step control: the CFL bound on the GPU, and a run stopped when it breaks.

After every step a reduction tree (max_speed.glsl, 16 elements per invocation and level) finds
the largest particle speed and a one-invocation pass (step_clock.glsl) updates the clock:
the next dt (the scene's, or lambda h / (c + max |v|) with ``dt = "cfl"``), the simulated time,
and the first step whose speed the step could not resolve.  All of it stays on the GPU; the
host reads the clock's one texel only every :data:`CHECK_EVERY` steps and before a read-back,
and then raises :class:`DivergedError` naming the first bad step, before a NaN reaches the
caller.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from fluidbench import kernels
from fluidbench.errors import DivergedError
from fluidbench.gl import GpuArray, Kernel, Pass, PingPong, recorder
from fluidbench.limits import HALF_MAX
from fluidbench.stages import State

if TYPE_CHECKING:
    from fluidbench.scene import Scene

FAN_IN = 16  # elements an invocation reduces, in max_speed.glsl and fluid_bounds.glsl
CHECK_EVERY = 16  # steps between reads of the clock


def reduction_sizes(n: int) -> list[int]:
    """Element counts of the reduction levels, down to one."""
    sizes = []
    while True:
        n = -(-n // FAN_IN)
        sizes.append(n)
        if n == 1:
            return sizes


class StepControl:
    """The GPU clock of a simulation (``state.clock``: the dt the force pass reads, the
    simulated time, the first step that broke the bound), advanced after every step, and the
    check that reads it."""

    def __init__(self, scene: Scene, defines: dict[str, object]) -> None:
        self.scene = scene
        self.reduce = Pass("max_speed", {**defines, "FAN_IN": FAN_IN})
        self.tick = Pass("step_clock", defines)
        self.levels = [GpuArray(size, 2) for size in reduction_sizes(scene.n)]

    @staticmethod
    def start(scene: Scene, clock: PingPong) -> None:
        """The clock of a simulation that has not stepped: dt, t = 0, no bad step."""
        clock.front.upload(np.array([scene.sph.dt, 0.0, -1.0, 0.0]))

    def run(self, state: State) -> None:
        """Reduce the new velocities and advance the clock (no read-back); ``state.step`` is
        the step just taken."""
        velocity = state.velocity.front
        source, count = velocity, state.n
        for level in self.levels:
            self.reduce.run(level.n, {"u_source": source, "speed": level}, u_count=count,
                            u_first=int(source is velocity))
            source, count = level, level.n
        clock = state.clock
        self.tick.run(1, {"u_speed": source, "u_clock": clock.front, "clock": clock.back},
                      u_dt=self.scene.sph.dt, u_step=float(state.step))
        clock.swap()

    @staticmethod
    def read(state: State) -> np.ndarray:
        """The clock: (dt of the next step, simulated time, first bad step or -1, its speed)."""
        return state.clock.front.read()[0].astype(np.float64)

    def check(self, state: State) -> None:
        """Raise :class:`DivergedError` if any step since the start broke the bound (a
        record's ``check`` op: the page reads the clock at the same point)."""
        if (record := recorder()) is not None:
            record.check(state.clock.front)
        _, _, first, speed = self.read(state)
        if first >= 0:
            raise DivergedError(diverged_message(self.scene, int(first), float(speed)))

    @property
    def nbytes(self) -> int:
        return sum(level.nbytes for level in self.levels)

    def release(self) -> None:
        for level in self.levels:
            level.release()


class FluidBounds:
    """The particles' bounding box, reduced on the GPU (fluid_bounds.glsl) into
    ``state.bounds``: two float texels (min xyz, max xyz), domain-local, that passes read with
    no read-back.  A tree of vertex passes, FAN_IN elements an invocation and level, as the
    step control's speed; :class:`FluidBoundsCompute` is its one-dispatch compute twin."""

    def __init__(self, scene: Scene | None = None, defines: object = None) -> None:
        self.reduce = Pass("fluid_bounds", {"FAN_IN": FAN_IN})
        self.levels: list[GpuArray] = []
        if scene is not None:
            self._allocate(scene.n)

    def _allocate(self, n: int) -> None:
        """The levels below the box: a (min, max) pair a group of FAN_IN."""
        self.release()
        self.levels = [GpuArray(2 * size, 4) for size in reduction_sizes(n)[:-1]]

    def run(self, state: State) -> None:
        if [level.n // 2 for level in self.levels] != reduction_sizes(state.n)[:-1]:
            self._allocate(state.n)
        position = state.position.front
        source, count = position, state.n
        for level in [*self.levels, state.bounds]:
            self.reduce.run(level.n, {"u_source": source, "box": level}, u_count=count,
                            u_first=int(source is position))
            source, count = level, level.n // 2

    @staticmethod
    def read(state: State) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) of the last run, float64 3-vectors."""
        box = state.bounds.read().astype(np.float64)
        return box[0, :3], box[1, :3]

    @property
    def nbytes(self) -> int:
        return sum(level.nbytes for level in self.levels)

    def release(self) -> None:
        for level in self.levels:
            level.release()
        self.levels = []


class FluidBoundsCompute(FluidBounds):
    """The same box in one compute dispatch (the compute backend)."""

    _RESET = np.array([np.finfo(np.float32).max] * 4 + [0.0] * 4, dtype=np.float32)

    def __init__(self, scene: Scene | None = None, defines: object = None) -> None:
        self.kernel = Kernel("fluid_bounds", {"FAN_IN": FAN_IN})
        self.levels = []

    def run(self, state: State) -> None:
        box = state.bounds
        box.buffer.write(self._RESET.tobytes())
        self.kernel.run(-(-state.n // FAN_IN),
                        {"position": state.position.front, "bounds": box}, u_count=state.n)
        box.sync()


def bounds_reference(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float64 (min, max) of domain-local positions, negatives (-0.0 included) as 0."""
    p = np.maximum(np.asarray(positions, dtype=np.float64)[:, :3], 0.0)
    return p.min(axis=0), p.max(axis=0)


def diverged_message(scene: Scene, step: int, speed: float) -> str:
    """One line naming the step, the speed, the bound and the way out."""
    sph = scene.sph
    if (speed < 0 or not math.isfinite(speed)) and scene.gpu.storage == "f16":
        # a pressure past half floats' largest value turns to inf in its half texture
        return (f"diverged at step {step}: a particle's speed is not finite (NaN or inf); "
                f"gpu.storage = \"f16\" holds pressures up to {HALF_MAX:g} Pa, which an impact "
                f"exceeds at c = {sph.speed_of_sound:g} m/s: use storage = \"f32\", or a "
                "lower sph.speed_of_sound")
    if speed < 0 or not math.isfinite(speed):
        return (f"diverged at step {step}: a particle's speed is not finite (NaN or inf); "
                f"lower sph.dt (now {sph.dt:g} s) or use dt = \"cfl\"")
    limit = kernels.cfl_speed_limit(sph.smoothing_length, sph.speed_of_sound, sph.dt, sph.cfl)
    bound = kernels.cfl_dt(sph.smoothing_length, sph.speed_of_sound, speed, sph.cfl)
    digits = 4  # enough digits that the speed and the limit it broke read differently
    while digits < 9 and f"{speed:.{digits}g}" == f"{limit:.{digits}g}":
        digits += 1
    return (f"diverged at step {step}: max speed {speed:.{digits}g} m/s exceeds the CFL "
            f"limit lambda h / dt - c = {limit:.{digits}g} m/s (lambda = {sph.cfl:g}, h = "
            f"{sph.smoothing_length:g}, c = {sph.speed_of_sound:g}); sph.dt = {sph.dt:g} s "
            f"must be <= lambda h / (c + max |v|) = {bound:.3g} s, or use dt = \"cfl\"")
