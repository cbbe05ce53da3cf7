"""Stage 7: the scalar field (report section 2.3).

S samples per axis, node-centred over the domain: sample (i, j, k) sits at
``domain.min + extent * (i, j, k) / (S - 1)`` and has linear index ``i + S * (j + S * k)``.
One vertex-shader invocation per sample (S^3 in all) does the scene's neighbourhood query over
the sorted particles and accumulates the colour field and its gradient in one pass:

    phi(x)      = sum_j (m / rho_j) W_poly6(|x - x_j|, h)
    grad phi(x) = sum_j (m / rho_j) grad W_poly6(x - x_j, h)

The output is a (S^3, 4) array (phi, grad phi) on the GPU; :func:`field_reference` is the float64
NumPy version over the same query.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fluidbench import kernels
from fluidbench.errors import InputError
from fluidbench.gl import GpuArray, Pass
from fluidbench.grid import GridSpec, cell_start, query_pairs
from fluidbench.scene import Domain, Scene


@dataclass(frozen=True)
class SampleGrid:
    """S^3 node-centred samples: sample (i, j, k) at ``origin + spacing * (i, j, k)``.

    On the GPU sample positions are relative to ``origin`` (as particle positions are relative to
    domain.min), so ``origin`` only enters when a mesh is mapped to world coordinates.
    """

    samples: int
    origin: tuple[float, float, float]
    spacing: tuple[float, float, float]

    def __post_init__(self) -> None:
        check_samples(self.samples)

    @classmethod
    def of_domain(cls, domain: Domain, samples: int) -> SampleGrid:
        return cls.from_bounds(domain.min, domain.max, samples)

    @classmethod
    def from_bounds(cls, lo: Sequence[float], hi: Sequence[float], samples: int) -> SampleGrid:
        """Sample (0, 0, 0) at ``lo`` and (S-1, S-1, S-1) at ``hi``."""
        check_samples(samples)
        lo_, hi_ = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        if lo_.shape != (3,) or hi_.shape != (3,) or not np.all(np.isfinite(lo_ + hi_)):
            raise InputError(f"bounds must be two finite 3-vectors, got {list(lo)}, {list(hi)}")
        if np.any(hi_ <= lo_):
            raise InputError(f"bounds: the upper corner {hi_.tolist()} must exceed the lower "
                             f"corner {lo_.tolist()} on every axis")
        spacing = (hi_ - lo_) / (samples - 1)
        return cls(samples, tuple(lo_.tolist()), tuple(spacing.tolist()))  # type: ignore[arg-type]

    @property
    def n(self) -> int:
        """Number of samples, S^3."""
        return self.samples**3

    @property
    def cells(self) -> int:
        """Number of marching-cubes cells, (S-1)^3."""
        return (self.samples - 1) ** 3

    @property
    def upper(self) -> np.ndarray:
        return np.asarray(self.origin) + np.asarray(self.spacing) * (self.samples - 1)

    def local_points(self) -> np.ndarray:
        """(S^3, 3) sample positions relative to ``origin``, in linear-index order."""
        s = self.samples
        idx = np.arange(self.n)
        nodes = np.stack([idx % s, (idx // s) % s, idx // (s * s)], axis=1)
        return nodes * np.asarray(self.spacing)


def check_samples(samples: int) -> None:
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 2:
        raise InputError(f"S (samples per axis) = {samples!r} is out of range: must be an "
                         "integer >= 2")


def as_volume(field: np.ndarray, samples: int) -> np.ndarray:
    """(S^3, ...) in linear-index order -> (S, S, S, ...) indexed [i, j, k] = (x, y, z)."""
    field = np.asarray(field)
    return field.reshape((samples, samples, samples) + field.shape[1:], order="F")


def from_volume(values: np.ndarray, spacing: Sequence[float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """An (S, S, S) array indexed [i, j, k] as the (S^3, 4) (phi, grad phi) the stages take,
    the gradient by central differences (one-sided at the border) with the given spacing."""
    values = np.asarray(values, dtype=np.float64)
    grad = np.gradient(values, *spacing, edge_order=1)
    out = np.empty(values.shape + (4,))
    out[..., 0] = values
    for axis in range(3):
        out[..., axis + 1] = grad[axis]
    return out.reshape(-1, 4, order="F")


# --------------------------------------------------------------------------- GPU stage


class Field:
    """S^3 invocations through transform feedback; writes (phi, grad phi) per sample."""

    name = "full"

    def __init__(self, defines: dict[str, object]) -> None:
        self.pass_ = Pass("field", defines, ["v_field"])

    def run(self, position: GpuArray, density: GpuArray, cell_start: GpuArray, out: GpuArray,
            grid: SampleGrid) -> None:
        """``position``/``density``/``cell_start``: the sorted particles and their index."""
        if out.n != grid.n or out.components != 4:
            raise ValueError(f"field array must be ({grid.n}, 4), got ({out.n}, {out.components})")
        self.pass_.run(grid.n, out, {"u_position": position, "u_density": density,
                                     "u_cell_start": cell_start},
                       u_samples=grid.samples, u_spacing=grid.spacing)


def gpu_field(scene: Scene, positions: np.ndarray, density: np.ndarray,
              samples: int) -> np.ndarray:
    """Run the field stage alone on NumPy inputs (domain-local positions in any order, their
    densities); returns (S^3, 4) float32.  For tests and benchmarks."""
    positions = np.asarray(positions, dtype=np.float64)
    spec = GridSpec.of(scene)
    keys = spec.keys_of(positions)
    order = np.argsort(keys, kind="stable")
    grid = SampleGrid.of_domain(scene.domain, samples)
    n = len(positions)
    pos4 = np.zeros((n, 4))
    pos4[:, :3] = positions[order]
    rho = np.zeros((n, 2))
    rho[:, 0] = np.asarray(density, dtype=np.float64)[order]
    arrays = [GpuArray(n, 4), GpuArray(n, 2), GpuArray(spec.n_keys + 1, 1, "i4"),
              GpuArray(grid.n, 4)]
    try:
        arrays[0].upload(pos4)
        arrays[1].upload(rho)
        arrays[2].upload(cell_start(keys[order], spec.n_keys).astype(np.int32))
        Field(kernels.shader_defines(scene)).run(*arrays, grid)
        return arrays[3].read()
    finally:
        for array in arrays:
            array.release()


# --------------------------------------------------------------------------- reference


def field_reference(scene: Scene, positions: np.ndarray, density: np.ndarray,
                    samples: int) -> np.ndarray:
    """Float64 (S^3, 4) (phi, grad phi) at domain-local positions, over the scene's query."""
    positions = np.asarray(positions, dtype=np.float64)
    density = np.asarray(density, dtype=np.float64)
    grid = SampleGrid.of_domain(scene.domain, samples)
    points = grid.local_points()
    h = scene.sph.smoothing_length
    i, j = query_pairs(GridSpec.of(scene), points, positions)
    d = points[i] - positions[j]
    keep = np.einsum("ij,ij->i", d, d) < h * h
    i, j, d = i[keep], j[keep], d[keep]
    volume = scene.particle_mass / density[j]
    out = np.zeros((grid.n, 4))
    out[:, 0] = np.bincount(i, weights=volume * kernels.poly6(np.linalg.norm(d, axis=1), h),
                            minlength=grid.n)
    grad = volume[:, None] * kernels.poly6_gradient(d, h)
    for axis in range(3):
        out[:, axis + 1] = np.bincount(i, weights=grad[:, axis], minlength=grid.n)
    return out
