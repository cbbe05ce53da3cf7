"""The uniform grid of C^3 space cells (report section 2.1) as float64 NumPy: cell of a point,
cell keys (linear or Z-order), the size of the key space and the neighbourhood query.

Points are relative to ``domain.min`` here exactly as on the GPU.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fluidbench.scene import Scene


@dataclass(frozen=True)
class GridSpec:
    cells: tuple[int, int, int]
    cell_size: tuple[float, float, float]
    query: str = "corner8"
    keys: str = "linear"

    @classmethod
    def of(cls, scene: Scene) -> GridSpec:
        return cls(scene.grid.cells, tuple(float(c) for c in scene.cell_size),  # type: ignore
                   scene.grid.query, scene.grid.keys)

    @property
    def n_keys(self) -> int:
        """Number of distinct keys: C^3 for linear keys, the next power of two cubed in Z-order."""
        if self.keys == "morton":
            side = 1 << int(np.ceil(np.log2(max(self.cells))))
            return side**3
        return int(np.prod(self.cells))

    def cell_of(self, p: np.ndarray) -> np.ndarray:
        c = np.floor(np.asarray(p, dtype=np.float64) / np.asarray(self.cell_size))
        return np.clip(c, 0, np.asarray(self.cells) - 1).astype(np.int64)

    def key(self, cell: np.ndarray) -> np.ndarray:
        cell = np.asarray(cell, dtype=np.int64)
        if self.keys == "morton":
            x, y, z = (_spread(cell[..., axis]) for axis in range(3))
            return x | (y << 1) | (z << 2)
        cx, cy, _ = self.cells
        return cell[..., 0] + cx * (cell[..., 1] + cy * cell[..., 2])

    def keys_of(self, p: np.ndarray) -> np.ndarray:
        return self.key(self.cell_of(p))

    def query_range(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inclusive cell ranges [lo, hi] (..., 3) the query visits for points p."""
        p = np.asarray(p, dtype=np.float64)
        cells = np.asarray(self.cells)
        if self.query == "cell27":
            c = self.cell_of(p)
            return np.maximum(c - 1, 0), np.minimum(c + 1, cells - 1)
        corner = np.floor(p / np.asarray(self.cell_size) + 0.5).astype(np.int64)
        return np.maximum(corner - 1, 0), np.minimum(corner, cells - 1)


def _spread(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.int64) & 0x3FF
    v = (v | (v << 16)) & 0x030000FF
    v = (v | (v << 8)) & 0x0300F00F
    v = (v | (v << 4)) & 0x030C30C3
    v = (v | (v << 2)) & 0x09249249
    return v


def cell_start(sorted_keys: np.ndarray, n_keys: int) -> np.ndarray:
    """Reference for stage 3: first index of every key (and N at the end)."""
    return np.searchsorted(sorted_keys, np.arange(n_keys + 1), side="left").astype(np.int64)


def query_pairs(spec: GridSpec, points: np.ndarray, positions: np.ndarray,
                radius: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """All (i, j) with particle j in a cell the query visits for point i (vectorised).

    With ``radius`` the cells are instead every cell that can hold a particle within that
    distance, which gives the true neighbours once filtered by distance.
    """
    points = np.asarray(points, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    keys = spec.keys_of(positions)
    order = np.argsort(keys, kind="stable")
    starts = cell_start(keys[order], spec.n_keys)
    cells = np.asarray(spec.cells)
    own = spec.cell_of(points)
    if radius is None:
        lo, hi = spec.query_range(points)
        reach = np.ones(3, dtype=np.int64)
    else:
        reach = np.ceil(radius / np.asarray(spec.cell_size)).astype(np.int64)
        lo, hi = np.maximum(own - reach, 0), np.minimum(own + reach, cells - 1)
    out_i, out_j = [], []
    for off in np.stack(np.meshgrid(*(np.arange(-r, r + 1) for r in reach), indexing="ij"),
                        axis=-1).reshape(-1, 3):
        target = own + off
        ok = np.all((target >= lo) & (target <= hi), axis=1)
        idx = np.nonzero(ok)[0]
        k = spec.key(target[idx])
        begin, count = starts[k], starts[k + 1] - starts[k]
        total = int(count.sum())
        if total == 0:
            continue
        rep = np.repeat(np.arange(idx.size), count)
        within = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        out_i.append(idx[rep])
        out_j.append(order[begin[rep] + within])
    if not out_i:
        return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
    return np.concatenate(out_i), np.concatenate(out_j)


def neighbours_seen(scene: Scene, local: np.ndarray, complete: bool = True, sample: int = 4096,
                    seed: int = 0) -> float:
    """Mean number of other particles closer than h that a particle's density sum sees, over
    a fixed random sample: every one (``complete``) or those in the cells the scene's query
    visits (the report's ``corner8`` misses some).  ``local`` is relative to domain.min."""
    local = np.asarray(local, dtype=np.float64)
    h = scene.sph.smoothing_length
    picks = np.random.default_rng(seed).choice(len(local), min(sample, len(local)),
                                               replace=False)
    i, j = query_pairs(GridSpec.of(scene), local[picks], local, radius=h if complete else None)
    d = local[picks][i] - local[j]
    near = (np.einsum("ij,ij->i", d, d) < h * h) & (j != picks[i])
    return float(np.count_nonzero(near)) / len(picks)
