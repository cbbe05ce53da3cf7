// Marching cubes with stream compaction (the CUDA marchingCubes sample's classify, scan,
// compact, generate) on inside bits, with one vertex per crossed grid edge as Flying Edges
// computes them:
//   INSIDE   one bit a node (phi > iso), 32 nodes a word: the one pass that reads phi, so the
//            field's 16-byte samples are read once, not once for every cell touching them
//   COUNT    one invocation a node row along x: its words and those of the rows above it in y
//            and z give, with a few bit operations, the row's crossed x, y and z edges (its
//            vertices) and the cells of its cell row whose corners differ; only those look
//            their triangle count up
//   scan     exclusive scans (scan.glsl) of the rows' triangle and vertex counts give each
//            row its first triangle and its first vertex
//   LIST     the rows again: an entry for every crossed edge (its vertex) and for every
//            triangle (cell, cube index, triangle of the case), in row order; its first
//            invocation writes the dispatch sizes of the last two passes and the indirect
//            draw's index count from the scans' totals
//   VERTICES one invocation a vertex: the field at the edge's two nodes, interpolated
//   GENERATE one invocation a triangle: the indices of its three edges' vertices, from
//            COUNT's edge masks, into the index buffer that the draw (the vertex and fragment
//            stages below) reads with glDrawElementsIndirect.
// The last two run the same work in every SIMD lane (llvmpipe runs a work group as 8-wide
// vectors, and divergent lanes cost as much as busy ones).
// Nothing is read back: the counts stay on the GPU.
// defines: LOCAL_SIZE=256 GENERATE=1
#if defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "compute_inc.glsl"
#include "mc_inc.glsl"
// bit k % 32 of word k / 32 is node k inside (k = x + S (y + S z), node_index's order)
#pragma buffer uint inside
#pragma buffer uint triangles     // by row, then its scan
#pragma buffer uint row_vertices  // by row, then its scan
// for every node row, word and axis: the crossed edges (a bit a node, as inside), and the
// vertex number of the first of them within the row's vertices
#pragma buffer uvec2 edge_words
#pragma buffer uint indices       // 3 a triangle
// a vertex's grid edge: its lower node (x | y << 10 | z << 20) | axis << 30
#pragma buffer uint edge_entries
// a triangle's cell (x | y << 10 | z << 20: S <= 1024) and its cube index | triangle of the
// case << 8: no division left for GENERATE
#pragma buffer uvec2 entries
// COMPACT_PLAN (stages/mesh.py): the indirect draw, the GENERATE and VERTICES dispatches,
// the cells with triangles, the triangles, the vertices (PLAN_* word offsets)
#pragma buffer uint plan
#pragma buffer float vertices     // 7 floats a vertex
uniform int u_count;
uniform int u_rows;      // S^2 node rows along x
uniform int u_capacity;  // triangles the index buffer holds, a third of the vertices
#define WORDS ((u_samples + 31) / 32)

// 32 inside bits of node row (y, z) from node x = 32 w on (bits past x = S - 1 are another
// row's); with u_closed, field_at's boundary samples, which read min(phi, u_outside) < u_iso
uint row_bits(int y, int z, int w) {
    if (y == u_samples || z == u_samples
        || (u_closed && (y == 0 || z == 0 || y == u_samples - 1 || z == u_samples - 1))) {
        return 0u;  // past the grid (the row above the last), or a wall
    }
    int bit = u_samples * (y + u_samples * z) + 32 * w;
    int shift = bit & 31;
    uint word = inside[bit >> 5];
    if (shift != 0) {
        word = (word >> shift) | (inside[(bit >> 5) + 1] << (32 - shift));
    }
    if (u_closed) {
        int last = u_samples - 1 - 32 * w;  // node x = S - 1's bit in this word
        word &= (w == 0 ? ~1u : ~0u) & (last < 32 ? ~(1u << last) : ~0u);
    }
    return word;
}

// Walks the cells of a cell row (y, z) 32 at a time: corner[c], bit j, is corner c
// (mc_inc.glsl's MC_CORNER) of cell x = 32 w + j.  The four node rows the cells touch are
// read once each, a word ahead, so the x + 1 corners come from the word after.
struct RowWalk {
    int y;
    int z;
    uint next[4];  // node rows (y, z), (y + 1, z), (y, z + 1), (y + 1, z + 1) from 32 w
};

RowWalk row_walk(int y, int z) {
    RowWalk walk;
    walk.y = y;
    walk.z = z;
    walk.next[0] = row_bits(y, z, 0);
    walk.next[1] = row_bits(y + 1, z, 0);
    walk.next[2] = row_bits(y, z + 1, 0);
    walk.next[3] = row_bits(y + 1, z + 1, 0);
    return walk;
}

void row_step(inout RowWalk walk, int w, out uint corner[8]) {
    uint here[4] = walk.next;
    if (w + 1 < WORDS) {
        walk.next[0] = row_bits(walk.y, walk.z, w + 1);
        walk.next[1] = row_bits(walk.y + 1, walk.z, w + 1);
        walk.next[2] = row_bits(walk.y, walk.z + 1, w + 1);
        walk.next[3] = row_bits(walk.y + 1, walk.z + 1, w + 1);
    }
    uint upper[4];
    for (int r = 0; r < 4; ++r) {
        upper[r] = (here[r] >> 1) | (walk.next[r] << 31);
    }
    corner[0] = here[0];
    corner[1] = upper[0];
    corner[2] = upper[1];
    corner[3] = here[1];
    corner[4] = here[2];
    corner[5] = upper[2];
    corner[6] = upper[3];
    corner[7] = here[3];
}

// bits of word w for x < limit
uint below(int limit, int w) {
    int n = limit - 32 * w;
    return n >= 32 ? 0xffffffffu : (1u << n) - 1u;
}

// the crossed grid edges from the nodes of word w of node row (y, z) along x, y and z
void crossed_edges(uint corner[8], int w, int y, int z, out uint edges[3]) {
    uint nodes = below(u_samples, w);
    edges[0] = (corner[0] ^ corner[1]) & below(u_samples - 1, w);
    edges[1] = y < u_samples - 1 ? (corner[0] ^ corner[3]) & nodes : 0u;
    edges[2] = z < u_samples - 1 ? (corner[0] ^ corner[4]) & nodes : 0u;
}

// the cells of word w whose corners are neither all inside nor all outside: the cells with
// triangles (every other case of the table has at least one)
uint crossed_cells(uint corner[8], int w) {
    uint all_in = corner[0];
    uint any_in = corner[0];
    for (int c = 1; c < 8; ++c) {
        all_in &= corner[c];
        any_in |= corner[c];
    }
    return any_in & ~all_in & below(u_samples - 1, w);
}

int cube_of(uint corner[8], int j) {
    int cube = 0;
    for (int c = 0; c < 8; ++c) {
        cube |= int((corner[c] >> j) & 1u) << c;
    }
    return cube;
}

int triangle_count(int cube) {
    return case_table[16 * cube + 15];
}

void store_vertex(int v, vec3 position, vec3 normal, int edge_id) {
    int base = 7 * v;
    vertices[base] = position.x;
    vertices[base + 1] = position.y;
    vertices[base + 2] = position.z;
    vertices[base + 3] = normal.x;
    vertices[base + 4] = normal.y;
    vertices[base + 5] = normal.z;
    vertices[base + 6] = intBitsToFloat(edge_id);
}

// The last passes' work, from the scans' totals (LIST's first invocation writes it: the
// scans are done by then): the indirect draw's command, the dispatches of VERTICES and
// GENERATE, the counts
void write_plan() {
    uint n_triangles = min(triangles[u_rows], uint(u_capacity));
    uint groups = (n_triangles + uint(LOCAL_SIZE) - 1u) / uint(LOCAL_SIZE);
    uint groups_x = min(groups, 65535u);  // a dispatch's GLES 3.1 limit along x
    plan[PLAN_DRAW] = 3u * n_triangles;
    plan[PLAN_DRAW + 1] = 1u;
    plan[PLAN_DRAW + 2] = 0u;
    plan[PLAN_DRAW + 3] = 0u;
    plan[PLAN_DRAW + 4] = 0u;
    plan[PLAN_GENERATE] = groups_x;
    plan[PLAN_GENERATE + 1] = groups_x == 0u ? 1u : (groups + groups_x - 1u) / groups_x;
    plan[PLAN_GENERATE + 2] = 1u;
    plan[PLAN_TRIANGLES] = triangles[u_rows];
    plan[PLAN_VERTICES] = row_vertices[u_rows];
    uint n_vertices = min(row_vertices[u_rows], uint(3 * u_capacity));
    groups = (n_vertices + uint(LOCAL_SIZE) - 1u) / uint(LOCAL_SIZE);
    groups_x = min(groups, 65535u);
    plan[PLAN_PLACE] = groups_x;
    plan[PLAN_PLACE + 1] = groups_x == 0u ? 1u : (groups + groups_x - 1u) / groups_x;
    plan[PLAN_PLACE + 2] = 1u;
}

void main() {
    int i = invocation();
    int cells_x = u_samples - 1;
#if defined INSIDE
    if (i >= u_count) {
        return;
    }
    if (i == 0) {
        plan[PLAN_CELLS] = 0u;  // COUNT adds the cells with triangles
    }
    // textureGather reads phi of a 2 x 2 block of texels at once: 32 texels of two texture
    // rows (TEX_WIDTH nodes apart), two words
    int words_x = TEX_WIDTH / 32;
    int x0 = 32 * (i % words_x);
    int row = 2 * (i / words_x);
    vec2 scale = 1.0 / vec2(textureSize(u_field, 0));
    uint lower = 0u;
    uint upper = 0u;
    for (int j = 0; j < 32; j += 2) {
        // at the corner between texels (x0 + j, row) and (x0 + j + 1, row + 1); components
        // x, y, z, w: (0, 1), (1, 1), (1, 0), (0, 0) from there
        vec4 phi = textureGather(u_field, vec2(x0 + j + 1, row + 1) * scale, 0);
        uvec4 bits = uvec4(greaterThan(phi, vec4(u_iso)));
        lower |= (bits.w | (bits.z << 1)) << j;
        upper |= (bits.x | (bits.y << 1)) << j;
    }
    inside[row * words_x + x0 / 32] = lower;
    inside[(row + 1) * words_x + x0 / 32] = upper;
#elif defined COUNT
    if (i >= u_count) {
        return;
    }
    int y = i % u_samples;
    int z = i / u_samples;
    bool cell_row = y < cells_x && z < cells_x;
    uint count = 0u;
    uint cells = 0u;
    uint row_vertex = 0u;
    RowWalk walk = row_walk(y, z);
    for (int w = 0; w < WORDS; ++w) {
        uint corner[8];
        row_step(walk, w, corner);
        uint edges[3];
        crossed_edges(corner, w, y, z, edges);
        for (int axis = 0; axis < 3; ++axis) {
            if (edges[axis] != 0u) {  // GENERATE reads the words of crossed edges alone
                edge_words[3 * (i * WORDS + w) + axis] = uvec2(edges[axis], row_vertex);
            }
            row_vertex += uint(bitCount(edges[axis]));
        }
        uint crossed = cell_row ? crossed_cells(corner, w) : 0u;
        cells += uint(bitCount(crossed));
        while (crossed != 0u) {
            int j = findLSB(crossed);
            crossed &= crossed - 1u;
            count += uint(triangle_count(cube_of(corner, j)));
        }
    }
    triangles[i] = count;
    row_vertices[i] = row_vertex;
    if (cells > 0u) {
        atomicAdd(plan[PLAN_CELLS], cells);
    }
    if (i == 0) {
        triangles[u_rows] = 0u;
        row_vertices[u_rows] = 0u;
    }
#elif defined LIST
    if (i >= u_count) {
        return;
    }
    if (i == 0) {
        write_plan();
    }
    int first = int(triangles[i]);
    int vertex = int(row_vertices[i]);
    bool has_triangles = int(triangles[i + 1]) != first;
    if (!has_triangles && int(row_vertices[i + 1]) == vertex) {
        return;
    }
    int y = i % u_samples;
    int z = i / u_samples;
    uint row_cell = uint(y << 10 | z << 20);
    RowWalk walk = row_walk(y, z);
    for (int w = 0; w < WORDS; ++w) {
        uint corner[8];
        row_step(walk, w, corner);
        uint edges[3];
        crossed_edges(corner, w, y, z, edges);
        for (int axis = 0; axis < 3; ++axis) {
            uint crossed = edges[axis];
            while (crossed != 0u) {
                int j = findLSB(crossed);
                crossed &= crossed - 1u;
                if (vertex < 3 * u_capacity) {
                    edge_entries[vertex] = row_cell | uint(32 * w + j) | uint(axis << 30);
                }
                ++vertex;
            }
        }
        uint crossed = has_triangles ? crossed_cells(corner, w) : 0u;
        while (crossed != 0u) {
            int j = findLSB(crossed);
            crossed &= crossed - 1u;
            int cube = cube_of(corner, j);
            int count = triangle_count(cube);
            for (int t = 0; t < count && first + t < u_capacity; ++t) {
                entries[first + t] = uvec2(row_cell | uint(32 * w + j), uint(cube | (t << 8)));
            }
            first += count;
        }
    }
#elif defined VERTICES
    if (uint(i) >= min(plan[PLAN_VERTICES], uint(3 * u_capacity))) {
        return;
    }
    uint edge = edge_entries[i];
    ivec3 n0 = ivec3(uvec3(edge) >> uvec3(0, 10, 20)) & 1023;
    vec3 position;
    vec3 normal;
    int edge_id;
    axis_vertex(n0, int(edge >> 30), position, normal, edge_id);
    store_vertex(i, position, normal, edge_id);
#elif defined GENERATE
    if (uint(i) >= min(plan[PLAN_TRIANGLES], uint(u_capacity))) {
        return;
    }
    uvec2 entry = entries[i];
    ivec3 cell = ivec3(entry.xxx >> uvec3(0, 10, 20)) & 1023;
    int cube = int(entry.y & 255u);
    int slot = 3 * int(entry.y >> 8);
    for (int v = 0; v < 3; ++v) {
        int e = triangle_edge(cube, slot + v);
        ivec3 n0 = cell + MC_EDGE_ORIGIN[e];
        int row = n0.y + u_samples * n0.z;
        uvec2 word = edge_words[3 * (row * WORDS + (n0.x >> 5)) + MC_EDGE_AXIS[e]];
        uint vertex = row_vertices[row] + word.y
                      + uint(bitCount(word.x & ((1u << (n0.x & 31)) - 1u)));
        indices[3 * i + v] = min(vertex, uint(3 * u_capacity - 1));  // LIST stored no more
    }
#else
#error "define INSIDE, COUNT, LIST, VERTICES or GENERATE"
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
