#version 310 es
// Marching cubes with stream compaction (the CUDA marchingCubes sample's classify, scan,
// compact, generate), by rows of cells along x as Flying Edges walks them: CLASSIFY walks its
// row of S - 1 cells, reusing each cell's x + 1 face as the next cell's x face, and counts the
// row's triangles; two exclusive scans (scan.glsl) over the (S - 1)^2 rows number the rows that
// have triangles and give each its first triangle; COMPACT lists those rows; PLAN, one
// invocation, writes the GENERATE dispatch size and the indirect draw's vertex count from the
// scans' totals; GENERATE walks only the listed rows and writes their triangles' vertices, in
// cell order, into a vertex buffer that the draw (the vertex and fragment stages below) reads
// with glDrawArraysIndirect.  Nothing is read back: the counts stay on the GPU.
// defines: LOCAL_SIZE=256 GENERATE=1
#if defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "compute_inc.glsl"
#include "mc_inc.glsl"
layout(std430, binding = 0) readonly buffer Field { vec4 field_data[]; };  // the texture's buffer
layout(std430, binding = 1) buffer Occupied { uint occupied[]; };  // by row, then its scan
layout(std430, binding = 2) buffer Triangles { uint triangles[]; };  // by row, then its scan
layout(std430, binding = 3) buffer Active { uint active_rows[]; };
// the indirect draw's command (vertices, instances, first, base instance), the GENERATE
// dispatch's work groups (x, y, z), the rows with triangles, the triangles
layout(std430, binding = 4) buffer Plan { uint plan[]; };
layout(std430, binding = 5) buffer Vertices { float vertices[]; };  // 7 floats a vertex
// cube indices, four cells a word, WORDS_PER_ROW words a row: GENERATE reads them back
// instead of the field
layout(std430, binding = 6) buffer Cubes { uint cubes[]; };
uniform int u_count;
uniform int u_rows;      // (S - 1)^2 rows of S - 1 cells along x
uniform int u_capacity;  // triangles the vertex buffer holds
#define WORDS_PER_ROW ((u_samples + 2) / 4)

int triangle_count(int cube) {
    int count = 0;
    if (cube != 0 && cube != 255) {
        for (int slot = 0; slot < 15 && triangle_edge(cube, slot) >= 0; slot += 3) {
            ++count;
        }
    }
    return count;
}

// whether node n is inside, as field_at(n).x > u_iso decides it (mc_inc.glsl), from the
// field's storage buffer: one float, not a texel of four
int inside(ivec3 n) {
    float phi = field_data[node_index(n)].x;
    if (u_closed && (any(equal(n, ivec3(0))) || any(equal(n, ivec3(u_samples - 1))))) {
        phi = min(phi, u_outside);
    }
    return phi > u_iso ? 1 : 0;
}

// the four corners of the cell face at x, as cube-index bits of the cell starting at x
int face_bits(int x, int y, int z, bool as_upper) {
    int b0 = inside(ivec3(x, y, z));
    int b1 = inside(ivec3(x, y + 1, z));
    int b2 = inside(ivec3(x, y, z + 1));
    int b3 = inside(ivec3(x, y + 1, z + 1));
    // corners 0, 3, 4, 7 lie on a cell's lower x face, 1, 2, 5, 6 on its upper one
    return as_upper ? (b0 << 1) | (b1 << 2) | (b2 << 5) | (b3 << 6)
                    : b0 | (b1 << 3) | (b2 << 4) | (b3 << 7);
}

int lower_from_upper(int upper) {
    return ((upper >> 1) & 1) | (((upper >> 2) & 1) << 3) | (((upper >> 5) & 1) << 4)
           | (((upper >> 6) & 1) << 7);
}

void emit(ivec3 cell, int cube, int first) {
    for (int slot = 0; slot < 15; ++slot) {
        int e = triangle_edge(cube, slot);
        if (e < 0 || first + slot / 3 >= u_capacity) {
            break;
        }
        vec3 position;
        vec3 normal;
        int edge_id;
        edge_vertex(cell, e, position, normal, edge_id);
        int base = 7 * (3 * first + slot);
        vertices[base] = position.x;
        vertices[base + 1] = position.y;
        vertices[base + 2] = position.z;
        vertices[base + 3] = normal.x;
        vertices[base + 4] = normal.y;
        vertices[base + 5] = normal.z;
        vertices[base + 6] = intBitsToFloat(edge_id);
    }
}

void main() {
    int i = invocation();
    int cells_x = u_samples - 1;
#if defined CLASSIFY
    if (i >= u_count) {
        return;
    }
    int y = i % cells_x;
    int z = i / cells_x;
    int lower = face_bits(0, y, z, false);
    uint count = 0u;
    uint word = 0u;
    for (int x = 0; x < cells_x; ++x) {
        int upper = face_bits(x + 1, y, z, true);
        int cube = lower | upper;
        count += uint(triangle_count(cube));
        word |= uint(cube) << (8 * (x & 3));
        if ((x & 3) == 3 || x == cells_x - 1) {
            cubes[i * WORDS_PER_ROW + (x >> 2)] = word;
            word = 0u;
        }
        lower = lower_from_upper(upper);
    }
    occupied[i] = count > 0u ? 1u : 0u;
    triangles[i] = count;
    if (i == 0) {
        occupied[u_rows] = 0u;
        triangles[u_rows] = 0u;
    }
#elif defined COMPACT
    if (i >= u_count) {
        return;
    }
    if (occupied[i + 1] != occupied[i]) {
        active_rows[occupied[i]] = uint(i);
    }
#elif defined PLAN
    if (i > 0) {
        return;  // one invocation plans; the rest of its work group must not
    }
    uint n_active = occupied[u_rows];
    uint n_triangles = min(triangles[u_rows], uint(u_capacity));
    plan[0] = 3u * n_triangles;
    plan[1] = 1u;
    plan[2] = 0u;
    plan[3] = 0u;
    plan[4] = (n_active + uint(LOCAL_SIZE) - 1u) / uint(LOCAL_SIZE);
    plan[5] = 1u;
    plan[6] = 1u;
    plan[7] = n_active;
    plan[8] = triangles[u_rows];
#elif defined GENERATE
    if (uint(i) >= plan[7]) {
        return;
    }
    int row = int(active_rows[i]);
    int y = row % cells_x;
    int z = row / cells_x;
    int first = int(triangles[row]);
    for (int w = 0; w < WORDS_PER_ROW; ++w) {
        uint word = cubes[row * WORDS_PER_ROW + w];
        if (word == 0u || word == 0xffffffffu) {
            continue;  // four cells wholly outside or inside
        }
        for (int k = 0; k < 4 && 4 * w + k < cells_x; ++k) {
            int cube = int((word >> (8 * k)) & 255u);
            int count = triangle_count(cube);
            if (count > 0) {
                emit(ivec3(4 * w + k, y, z), cube, first);
                first += count;
            }
        }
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
