// Geometry-shader marching cubes (report section 2.4): one vertex invocation per cell computes
// its cube index and one geometry-shader invocation emits the cell's 0-5 triangles.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "mc_inc.glsl"
flat out int v_cell;
flat out int v_cube;
void main() {
    v_cell = gl_VertexID;
    v_cube = cube_index(cell_coords(gl_VertexID));
}
#elif defined GEOMETRY_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "mc_inc.glsl"
layout(points) in;
layout(triangle_strip, max_vertices = 15) out;
flat in int v_cell[];
flat in int v_cube[];
uniform mat4 u_mvp;
#pragma output vec3 position   // domain-local
#pragma output vec3 normal     // out of the fluid
#pragma output int edge        // the grid edge the vertex lies on
void main() {
    int cube = v_cube[0];
    if (cube == 0 || cube == 255) {
        return;
    }
    ivec3 cell = cell_coords(v_cell[0]);
    for (int slot = 0; slot < 15; slot += 3) {
        if (triangle_edge(cube, slot) < 0) {
            break;
        }
        for (int k = 0; k < 3; ++k) {
            edge_vertex(cell, triangle_edge(cube, slot + k), v_position, v_normal, v_edge);
            gl_Position = u_mvp * vec4(v_position, 1.0);
            EmitVertex();
        }
        EndPrimitive();
    }
}
#elif defined FRAGMENT_SHADER
#include "shade_inc.glsl"
#endif
