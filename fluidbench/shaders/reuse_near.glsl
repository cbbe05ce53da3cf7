// Field reuse in vertex passes: the cells near a change.  One invocation per cell (its linear
// index) ORs the marks of the 27 cells within one cell of it (reuse_scatter.glsl's
// MARK_CELLS, read back), so that a sample learns whether a cell within its reach was marked
// from at most eight of these (field.glsl's REUSE) rather than up to 64 marks.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
#pragma input uvec4 u_marks        // x: nonzero where a changed particle is or was, by cell
#pragma output uint near           // 1 where a cell within one cell of this one is marked
void main() {
    int i = gl_VertexID;
    ivec3 c = ivec3(i % CELLS.x, (i / CELLS.x) % CELLS.y, i / (CELLS.x * CELLS.y));
    ivec3 lo = max(c - 1, ivec3(0));
    ivec3 hi = min(c + 1, CELLS - 1);
    uint marked = 0u;
    for (int z = lo.z; z <= hi.z; ++z) {
        for (int y = lo.y; y <= hi.y; ++y) {
            for (int x = lo.x; x <= hi.x; ++x) {
                marked |= texelFetch(u_marks, texel(cell_index(ivec3(x, y, z))), 0).x;
            }
        }
    }
    store_near(i, marked != 0u ? 1u : 0u);
}
#endif
