"""The marching-cubes case table (report section 1.2), derived from the cube's geometry.

Corners and edges are numbered as in Bourke's tables (corner 0 at the origin, 1 along x, 3 along
y, 4 along z); bit c of a cube index is set when corner c is *higher* than the iso value (the
report's convention), i.e. inside the fluid.

Rather than a transcribed 4096-entry listing, the table is derived: on every cube face the iso
line cuts off each maximal run of inside corners (an ambiguous face with two diagonal inside
corners therefore separates them).  That decision depends only on the face's four corners, so
two cells sharing a face always agree and the surface has no cracks; the face segments chain into
loops around the cube, and each loop is fanned into triangles from an apex whose chords stay off
the faces (so every mesh edge has exactly two triangles).  Loops are traversed so that every
triangle's normal (right-hand rule) points out of the inside region, towards decreasing values.
The longest loop has 7 vertices, so no case needs more than 5 triangles (15 slots).
"""

from __future__ import annotations

from functools import cache

import numpy as np

#: Corner c of a cell sits at offset CORNERS[c] (x, y, z) from the cell's lowest node.
CORNERS = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0),
                    (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)], dtype=np.int64)

#: Edge e joins corners EDGES[e].
EDGES = np.array([(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
                  (0, 4), (1, 5), (2, 6), (3, 7)], dtype=np.int64)

MAX_TRIANGLES = 5
SLOTS = 3 * MAX_TRIANGLES


def _faces() -> list[list[int]]:
    """The 6 faces as corner lists, counter-clockwise seen from outside the cube."""
    faces = []
    for axis in range(3):
        for side in (0, 1):
            corners = [c for c in range(8) if CORNERS[c, axis] == side]
            centre = CORNERS[corners].mean(axis=0)
            normal = np.zeros(3)
            normal[axis] = 1.0 if side else -1.0
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            v = np.cross(normal, u)
            angle = [np.arctan2((CORNERS[c] - centre) @ v, (CORNERS[c] - centre) @ u)
                     for c in corners]
            faces.append([corners[i] for i in np.argsort(angle)])
    return faces


FACES = np.array(_faces(), dtype=np.int64)


def edge_of(a: int, b: int) -> int:
    hits = np.nonzero(((EDGES[:, 0] == a) & (EDGES[:, 1] == b))
                      | ((EDGES[:, 0] == b) & (EDGES[:, 1] == a)))[0]
    return int(hits[0])


def edge_axis_origin() -> tuple[np.ndarray, np.ndarray]:
    """Each edge as (axis, offset of its lower corner): the key of a vertex shared by cells."""
    a, b = CORNERS[EDGES[:, 0]], CORNERS[EDGES[:, 1]]
    axis = np.argmax(np.abs(b - a), axis=1)
    return axis, np.minimum(a, b)


def face_segments(case: int, face: list[int] | np.ndarray) -> list[tuple[int, int]]:
    """The iso-line segments of one face as (exit edge, entry edge), walking the face
    counter-clockwise from outside; the inside region lies to the left of exit -> entry."""
    inside = [(case >> c) & 1 for c in range(8)]
    segments = []
    for i in range(4):
        a, b = int(face[i]), int(face[(i + 1) % 4])
        if inside[a] and not inside[b]:
            j = i
            while inside[int(face[(j - 1) % 4])]:
                j -= 1
            segments.append((edge_of(a, b), edge_of(int(face[(j - 1) % 4]), int(face[j % 4]))))
    return segments


def case_triangles(case: int) -> list[tuple[int, int, int]]:
    """Triangles (as edge triples) of one case."""
    successor: dict[int, int] = {}
    for face in FACES:
        for exit_edge, entry_edge in face_segments(case, face):
            # the cap runs against the face patch's boundary: entry -> exit
            successor[entry_edge] = exit_edge
    triangles, seen = [], set()
    for start in sorted(successor):
        if start in seen:
            continue
        loop, edge = [start], successor[start]
        seen.add(start)
        while edge != start:
            loop.append(edge)
            seen.add(edge)
            edge = successor[edge]
        apex = next(a for a in range(len(loop)) if _fan_is_manifold(loop[a:] + loop[:a]))
        loop = loop[apex:] + loop[:apex]
        triangles += [(loop[0], loop[k], loop[k + 1]) for k in range(1, len(loop) - 1)]
    return triangles


def _shares_face(a: int, b: int) -> bool:
    ends = set(EDGES[a].tolist()) | set(EDGES[b].tolist())
    return any(ends <= set(face.tolist()) for face in FACES)


def _fan_is_manifold(loop: list[int]) -> bool:
    """A fan chord between two points of one face would lie in that face, where the cell
    across it may draw the same chord: four triangles on one mesh edge.  Every loop has an apex
    whose fan avoids such chords."""
    return not any(_shares_face(loop[0], loop[k]) for k in range(2, len(loop) - 1))


@cache
def triangle_table() -> np.ndarray:
    """(256, 16) int32: case -> up to 5 edge triples, padded with -1 (16 columns: the last
    is always -1, which keeps a row a power of two wide as an integer texture)."""
    table = np.full((256, SLOTS + 1), -1, dtype=np.int32)
    for case in range(256):
        flat = [e for tri in case_triangles(case) for e in tri]
        table[case, : len(flat)] = flat
    table.setflags(write=False)
    return table


def triangle_counts() -> np.ndarray:
    return (triangle_table() >= 0).sum(axis=1) // 3
