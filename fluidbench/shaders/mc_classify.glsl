// Classic marching cubes, pass 1 (report section 2.4): one invocation per cell ((S-1)^3 in all)
// computes the cell's 8-bit cube index.
#if defined VERTEX_SHADER
#include "surface_precision_inc.glsl"
precision highp int;
#include "common_inc.glsl"
#include "mc_inc.glsl"
#pragma output int cube  // its 8-bit cube index, per cell
void main() {
    store_cube(gl_VertexID, cube_index(cell_coords(gl_VertexID)));
}
#endif
