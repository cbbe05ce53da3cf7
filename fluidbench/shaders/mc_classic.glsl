// Classic marching cubes, pass 2 (report section 2.4): 15 vertex invocations per cell, drawn as
// triangles with the rasteriser on.  Slot s of a cell emits the vertex on the edge the case table
// names, or a degenerate vertex where the case has fewer than s / 3 + 1 triangles: all three
// vertices of such a triangle coincide, so it covers no pixel.
#if defined VERTEX_SHADER
#include "surface_precision_inc.glsl"
precision highp int;
#include "common_inc.glsl"
#include "mc_inc.glsl"
#pragma input int u_cubes      // the cube index of every cell (mc_classify.glsl)
#pragma output vec3 position   // domain-local
#pragma output vec3 normal     // out of the fluid
#pragma output int edge        // the grid edge the vertex lies on; -1: a degenerate slot
uniform mat4 u_mvp;
void main() {
    int cell = gl_VertexID / 15;
    int slot = gl_VertexID - 15 * cell;
    int e = triangle_edge(texelFetch(u_cubes, texel(cell), 0).r, slot);
    if (e < 0) {
        v_position = vec3(0.0);
        v_normal = vec3(0.0);
        v_edge = -1;
        gl_Position = vec4(2.0, 2.0, 2.0, 1.0);
        return;
    }
    edge_vertex(cell_coords(cell), e, v_position, v_normal, v_edge);
    gl_Position = u_mvp * vec4(v_position, 1.0);
}
#elif defined FRAGMENT_SHADER
#include "shade_inc.glsl"
#endif
