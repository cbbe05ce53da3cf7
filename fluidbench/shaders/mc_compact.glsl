#version 310 es
// Marching cubes with stream compaction (the CUDA marchingCubes sample's shape): CLASSIFY gives
// every cell its cube index and triangle count; two exclusive scans (scan.glsl) number the
// non-empty cells and give each its first triangle; COMPACT lists the non-empty cells; PLAN,
// one invocation, writes the GENERATE dispatch size and the indirect draw's vertex count from
// the scans' totals; GENERATE, one invocation per non-empty cell only, writes its triangles'
// vertices into a vertex buffer that the draw (the vertex and fragment stages below) reads with
// glDrawArraysIndirect.  Nothing is read back: the counts stay on the GPU.
// defines: LOCAL_SIZE=256 GENERATE=1
#if defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "compute_inc.glsl"
#include "mc_inc.glsl"
layout(std430, binding = 0) buffer Cubes { int cubes[]; };
layout(std430, binding = 1) buffer Occupied { uint occupied[]; };  // then its scan
layout(std430, binding = 2) buffer Triangles { uint triangles[]; };  // then its scan
layout(std430, binding = 3) buffer Active { uint active_cells[]; };
// the indirect draw's command (vertices, instances, first, base instance), the GENERATE
// dispatch's work groups (x, y, z), the non-empty cells, the triangles
layout(std430, binding = 4) buffer Plan { uint plan[]; };
layout(std430, binding = 5) buffer Vertices { float vertices[]; };  // 7 floats a vertex
uniform int u_count;
uniform int u_cells;
uniform int u_capacity;  // triangles the vertex buffer holds
void main() {
    int i = invocation();
#if defined CLASSIFY
    if (i >= u_count) {
        return;
    }
    int cube = cube_index(cell_coords(i));
    uint count = 0u;
    if (cube != 0 && cube != 255) {
        for (int slot = 0; slot < 15 && triangle_edge(cube, slot) >= 0; slot += 3) {
            ++count;
        }
    }
    cubes[i] = cube;
    occupied[i] = count > 0u ? 1u : 0u;
    triangles[i] = count;
    if (i == 0) {
        occupied[u_cells] = 0u;
        triangles[u_cells] = 0u;
    }
#elif defined COMPACT
    if (i >= u_count) {
        return;
    }
    if (occupied[i + 1] != occupied[i]) {
        active_cells[occupied[i]] = uint(i);
    }
#elif defined PLAN
    if (i > 0) {
        return;  // one invocation plans; the rest of its work group must not
    }
    uint n_active = occupied[u_cells];
    uint n_triangles = min(triangles[u_cells], uint(u_capacity));
    plan[0] = 3u * n_triangles;
    plan[1] = 1u;
    plan[2] = 0u;
    plan[3] = 0u;
    plan[4] = (n_active + uint(LOCAL_SIZE) - 1u) / uint(LOCAL_SIZE);
    plan[5] = 1u;
    plan[6] = 1u;
    plan[7] = n_active;
    plan[8] = triangles[u_cells];
#elif defined GENERATE
    if (uint(i) >= plan[7]) {
        return;
    }
    int cell = int(active_cells[i]);
    int cube = cubes[cell];
    ivec3 coords = cell_coords(cell);
    int first = int(triangles[cell]);
    for (int slot = 0; slot < 15; ++slot) {
        int e = triangle_edge(cube, slot);
        if (e < 0 || first + slot / 3 >= u_capacity) {
            break;
        }
        vec3 position;
        vec3 normal;
        int edge_id;
        edge_vertex(coords, e, position, normal, edge_id);
        int base = 7 * (3 * first + slot);
        vertices[base] = position.x;
        vertices[base + 1] = position.y;
        vertices[base + 2] = position.z;
        vertices[base + 3] = normal.x;
        vertices[base + 4] = normal.y;
        vertices[base + 5] = normal.z;
        vertices[base + 6] = intBitsToFloat(edge_id);
    }
#else
#error "define CLASSIFY, COMPACT, PLAN or GENERATE"
#endif
}
#elif defined VERTEX_SHADER
precision highp float;
in vec3 in_position;
in vec3 in_normal;
uniform mat4 u_mvp;
out vec3 v_position;
out vec3 v_normal;
void main() {
    v_position = in_position;
    v_normal = in_normal;
    gl_Position = u_mvp * vec4(in_position, 1.0);
}
#elif defined FRAGMENT_SHADER
#include "shade_inc.glsl"
#endif
