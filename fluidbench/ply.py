"""Binary little-endian PLY: vertices with per-vertex normals and triangle faces.

Readable by MeshLab, Blender, Open3D and trimesh.  :func:`read_ply` reads back what
:func:`write_ply` writes (for tests and round trips), not PLY in general.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fluidbench.errors import InputError
from fluidbench.outputs import atomic

_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                    ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")])
_FACE = np.dtype([("count", "u1"), ("index", "<i4", 3)])


def write_ply(path: str | Path, vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray,
              comment: str = "") -> None:
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or np.shape(normals) != vertices.shape:
        raise ValueError(f"vertices and normals must be (V, 3), got {vertices.shape}, "
                         f"{np.shape(normals)}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got {faces.shape}")
    for what, values in (("vertices", vertices), ("normals", normals)):
        # float32 on disk: a value beyond it, or a NaN, would be written as inf or NaN
        big = np.asarray(values, dtype=np.float64)
        if not np.all(np.isfinite(big)) or np.any(np.abs(big) > np.finfo(np.float32).max):
            raise ValueError(f"the mesh's {what} are not all finite in float32; not written")
    vert = np.empty(len(vertices), _VERTEX)
    for k, name in enumerate(("x", "y", "z")):
        vert[name] = vertices[:, k]
        vert["n" + name] = np.asarray(normals)[:, k]
    face = np.empty(len(faces), _FACE)
    face["count"] = 3
    face["index"] = faces
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {line}" for line in comment.splitlines() if line]
    lines += [f"element vertex {len(vert)}"]
    lines += [f"property float {name}" for name in _VERTEX.names]
    lines += [f"element face {len(face)}", "property list uchar int vertex_indices", "end_header"]
    if not (np.all(np.isfinite(vert["x"])) and np.all(np.isfinite(vert["y"]))
            and np.all(np.isfinite(vert["z"]))):
        raise InputError(f"{path}: the mesh's vertices are not finite in float32 (PLY's "
                         "float); nothing written")
    with atomic(path) as out:
        out.write(("\n".join(lines) + "\n").encode("ascii"))
        out.write(vert.tobytes())
        out.write(face.tobytes())


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, normals, faces) of a file :func:`write_ply` wrote."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    counts = {line.split()[1]: int(line.split()[2]) for line in header
              if line.startswith("element")}
    n_vert, n_face = counts["vertex"], counts["face"]
    vert = np.frombuffer(data, _VERTEX, count=n_vert, offset=end)
    face = np.frombuffer(data, _FACE, count=n_face, offset=end + n_vert * _VERTEX.itemsize)
    vertices = np.stack([vert[k] for k in ("x", "y", "z")], axis=1)
    normals = np.stack([vert[k] for k in ("nx", "ny", "nz")], axis=1)
    return vertices, normals, face["index"].astype(np.int64)


def write_points(path: str | Path, positions: np.ndarray, attributes: dict[str, np.ndarray],
                 comment: str = "") -> None:
    """A point cloud: vertices x, y, z and one float property per named (N,) or (N, 3)
    attribute (a vector becomes NAME_x, NAME_y, NAME_z), no faces."""
    positions = np.asarray(positions)
    columns = {"x": positions[:, 0], "y": positions[:, 1], "z": positions[:, 2]}
    for name, values in attributes.items():
        values = np.asarray(values)
        if values.ndim == 2:
            columns.update({f"{name}_{axis}": values[:, k] for k, axis in enumerate("xyz")})
        else:
            columns[name] = values
    for name, values in columns.items():
        big = np.asarray(values, dtype=np.float64)
        if len(big) != len(positions):
            raise ValueError(f"{name}: {len(big)} values for {len(positions)} points")
        if not np.all(np.isfinite(big)) or np.any(np.abs(big) > np.finfo(np.float32).max):
            raise ValueError(f"the points' {name} are not all finite in float32; not written")
    vert = np.empty(len(positions), np.dtype([(name, "<f4") for name in columns]))
    for name, values in columns.items():
        vert[name] = values
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {line}" for line in comment.splitlines() if line]
    lines += [f"element vertex {len(vert)}"]
    lines += [f"property float {name}" for name in columns] + ["end_header"]
    with atomic(path) as out:
        out.write(("\n".join(lines) + "\n").encode("ascii"))
        out.write(vert.tobytes())


def read_points(path: str | Path) -> dict[str, np.ndarray]:
    """The float properties of a point cloud :func:`write_points` wrote, by name."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    names = [line.split()[2] for line in header if line.startswith("property float")]
    vert = np.frombuffer(data, np.dtype([(name, "<f4") for name in names]), count=count,
                         offset=end)
    return {name: vert[name].copy() for name in names}
