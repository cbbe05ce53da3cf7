"""The work every tool is given, defined once so that "the same work" is a fact, not a hope.

Each peer subprocess rebuilds its inputs from these functions and a few numbers (N, S, a seed)
instead of receiving megabytes through a pipe; the functions are deterministic, so every tool
sees bit-identical inputs.  They import nothing beyond NumPy and fluidbench's scene, so a child
that runs a peer loads only that peer's libraries.

``grid``  N points uniform in the unit cube over C^3 cells of size h = 1/C, about 8 per cell
``step``  the shipped ``dam-break`` scaled to about N particles (h, spacing, C and dt shrink
          together, :meth:`fluidbench.scene.Scene.scaled`)
``mesh``  a smooth field of Gaussian blobs sampled node-centred at S^3 points of the unit cube
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

WORKS = ("grid", "step", "mesh")
GRID_PER_CELL = 8
STEP_SCENE = "dam-break"
MESH_ISO = 0.5
_BLOBS = 12


# --------------------------------------------------------------------------- grid


@dataclass(frozen=True)
class GridWork:
    positions: np.ndarray  # (N, 3) float32 in [0, 1)^3, shuffled (no order to exploit)
    cells: int  # C per axis
    h: float  # cell size = 1 / C

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])


def grid_cells(n: int) -> int:
    return max(1, round((n / GRID_PER_CELL) ** (1.0 / 3.0)))


def grid_work(n: int, seed: int = 0) -> GridWork:
    rng = np.random.default_rng(seed)
    cells = grid_cells(n)
    positions = rng.random((n, 3), dtype=np.float32)
    return GridWork(positions, cells, 1.0 / cells)


def grid_keys(positions: np.ndarray, cells: int) -> np.ndarray:
    """Linear cell keys x + C (y + C z), as fluidbench's ``cell_keys`` pass computes them."""
    cell = np.clip((positions * cells).astype(np.int64), 0, cells - 1)
    return cell[:, 0] + cells * (cell[:, 1] + cells * cell[:, 2])


# --------------------------------------------------------------------------- step


def step_scene(n: int, values: dict | None = None):  # -> fluidbench.scene.Scene
    """``dam-break`` with about n particles and without its ``[surface]`` (the step alone, as
    the peers take it); ``values`` are dotted scene keys for a variant."""
    from fluidbench.scene import QueryCoverageWarning, Scene

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        shipped = Scene.load(STEP_SCENE)
        raw = {key: value for key, value in shipped.raw.items() if key != "surface"}
        scene = Scene.from_dict(raw, shipped.source).scaled(n)
        return scene.with_values(values) if values else scene


# --------------------------------------------------------------------------- mesh


@dataclass(frozen=True)
class MeshWork:
    field: np.ndarray  # (S, S, S) float32, axis order [i, j, k] = (x, y, z)
    iso: float
    spacing: float  # 1 / (S - 1): sample (i, j, k) sits at spacing * (i, j, k)

    @property
    def samples(self) -> int:
        return int(self.field.shape[0])


def mesh_work(samples: int, seed: int = 0) -> MeshWork:
    """Gaussian blobs of random centres and radii; the same blobs at every S, so the surface
    (and its area) is the same shape sampled more finely as S grows."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.2, 0.8, (_BLOBS, 3))
    radii = rng.uniform(0.08, 0.16, _BLOBS)
    axis = np.linspace(0.0, 1.0, samples)
    field = np.zeros((samples, samples, samples), dtype=np.float64)
    for c, r in zip(centres, radii, strict=True):
        gx, gy, gz = (np.exp(-((axis - c[a]) ** 2) / (2 * r * r)) for a in range(3))
        field += gx[:, None, None] * gy[None, :, None] * gz[None, None, :]
    return MeshWork(field.astype(np.float32), MESH_ISO, 1.0 / (samples - 1))


def mesh_metrics(vertices: np.ndarray, faces: np.ndarray | None = None) -> dict[str, float]:
    """Triangle count and area of a mesh, the same way for every tool.

    ``faces`` indexes ``vertices``; without it, every three consecutive vertices are one
    triangle (a triangle soup, as fluidbench's transform feedback captures it).  Degenerate
    triangles (zero area, which a 15-vertex classic pass emits for unused slots) are not
    counted: they are no surface.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    tri = v.reshape(-1, 3, 3) if faces is None else v[np.asarray(faces, dtype=np.int64)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    doubled = np.linalg.norm(cross, axis=1)
    scale = float(np.abs(v).max()) if v.size else 1.0
    real = doubled > 1e-12 * scale * scale
    return {"triangles": int(np.count_nonzero(real)), "area": float(0.5 * doubled[real].sum())}


def same_mesh(a: dict[str, float], b: dict[str, float], triangles_tol: float = 0.01,
              area_tol: float = 0.005) -> bool:
    """Two extractions of one field agree: triangle counts within 1 % (tables differ only on
    ambiguous cubes) and areas within 0.5 %."""
    ta, tb = a["triangles"], b["triangles"]
    if max(ta, tb) == 0:
        return ta == tb
    return (abs(ta - tb) <= triangles_tol * max(ta, tb)
            and math.isclose(a["area"], b["area"], rel_tol=area_tol))
