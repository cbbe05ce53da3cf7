#version 310 es
// Field reuse (the report's conclusion): recompute only the samples whose neighbourhood
// changed since the field was last computed there, at a cost that follows the change, not S^3.
// PARTICLES compares every particle with what it was when it last counted as changed (its
// position, and its density as a length h d rho / rho0, kept by particle id because slots
// change every sort); one that changed by more than u_eps becomes its own new reference and
// marks the cell it is in and the cell it was in: the first mark of a cell lists it.  PLAN
// sizes MARK, which visits for every listed cell the samples whose query can reach it (those
// within one cell of it, whichever query) and lists each such sample once; PLAN then sizes
// the field's compute twin over the sample list (indirect dispatch, no read-back) and CLEAR,
// which unmarks the listed cells and samples.  A sample that no particle can reach is never
// listed unless a particle left its reach, and then computes to zero.  With u_eps = 0 every
// change counts, so every sample whose value can differ is recomputed: the result is the full
// field's.
// defines: LOCAL_SIZE=256 MARK=1
#if defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
#include "compute_inc.glsl"
layout(std430, binding = 0) readonly buffer Position { vec4 u_position[]; };
layout(std430, binding = 1) readonly buffer Density { vec2 u_density[]; };
layout(std430, binding = 4) buffer Samples { uint sample_list[]; };
// 0-2: the field's work groups, 3: listed samples; 4-6: CLEAR's work groups, 7: listed cells;
// 8-10: MARK's work groups; 11, 12: the cell and sample counters being filled
layout(std430, binding = 5) buffer Plan { uint plan[]; };
layout(std430, binding = 6) readonly buffer Ids { int u_ids[]; };
layout(std430, binding = 7) buffer Reference { vec4 reference[]; };  // x, rho by particle id
layout(std430, binding = 8) buffer CellMarks { uint cell_marked[]; };  // by cell key
layout(std430, binding = 9) buffer SampleMarks { uint sample_marked[]; };  // by sample
layout(std430, binding = 10) buffer Cells { uint cell_list[]; };  // x | y << 10 | z << 20
uniform int u_count;
uniform int u_samples;
uniform vec3 u_spacing;
uniform float u_eps;
uniform ivec3 u_box;  // samples per axis a cell's reach can span
const float REACH_MARGIN = 1.01;  // cells: one, and a little for rounding

void mark_cell(ivec3 c) {
    if (atomicExchange(cell_marked[cell_key(c)], 1u) == 0u) {
        cell_list[atomicAdd(plan[11], 1u)] = uint(c.x | (c.y << 10) | (c.z << 20));
    }
}

uint groups(uint invocations) {
    return (invocations + uint(LOCAL_SIZE) - 1u) / uint(LOCAL_SIZE);
}

void main() {
    int i = invocation();
#if defined PARTICLES
    if (i >= u_count) {
        return;
    }
    vec3 x = u_position[i].xyz;
    float rho = u_density[i].x;
    int id = u_ids[i];
    vec4 was = reference[id];
    float change = max(distance(x, was.xyz), H * abs(rho - was.w) / RHO0);
    if (change > u_eps) {
        mark_cell(cell_of(x));
        mark_cell(cell_of(was.xyz));
        reference[id] = vec4(x, rho);
    }
#elif defined PLAN_MARK
    if (i > 0) {
        return;  // one invocation plans; the rest of its work group must not
    }
    plan[8] = groups(plan[11] * uint(u_box.y * u_box.z));
    plan[9] = 1u;
    plan[10] = 1u;
#elif defined MARK
    // one invocation per row (along x) of the samples within one cell of a listed cell c: a
    // corner8 or cell27 query from anywhere else cannot reach c (with a margin for rounding)
    int per_cell = u_box.y * u_box.z;
    int k = i / per_cell;
    if (uint(k) >= plan[11]) {
        return;
    }
    uint code = cell_list[k];
    ivec3 c = ivec3(int(code & 1023u), int((code >> 10) & 1023u), int(code >> 20));
    vec3 reach_lo = (vec3(c) - REACH_MARGIN) * CELL_SIZE;
    vec3 reach_hi = (vec3(c) + 1.0 + REACH_MARGIN) * CELL_SIZE;
    int o = i - k * per_cell;
    ivec3 lo = ivec3(floor(reach_lo / u_spacing));
    ivec3 node = ivec3(lo.x, lo.y + o % u_box.y, lo.z + o / u_box.y);
    for (int step = 0; step < u_box.x; ++step, ++node.x) {
        vec3 x = vec3(node) * u_spacing;
        if (any(lessThan(node, ivec3(0))) || any(greaterThanEqual(node, ivec3(u_samples)))
            || any(lessThan(x, reach_lo)) || any(greaterThan(x, reach_hi))) {
            continue;
        }
        int s = node.x + u_samples * (node.y + u_samples * node.z);
        if (atomicExchange(sample_marked[s], 1u) == 0u) {
            sample_list[atomicAdd(plan[12], 1u)] = uint(s);
        }
    }
#elif defined PLAN_FIELD
    if (i > 0) {
        return;  // one invocation plans; the rest of its work group must not
    }
    uint listed = plan[12];
    uint cells = plan[11];
    plan[0] = groups(listed);
    plan[1] = 1u;
    plan[2] = 1u;
    plan[3] = listed;
    plan[4] = groups(max(listed, cells));
    plan[5] = 1u;
    plan[6] = 1u;
    plan[7] = cells;
    plan[11] = 0u;
    plan[12] = 0u;
#elif defined CLEAR
    if (uint(i) < plan[3]) {
        sample_marked[sample_list[i]] = 0u;
    }
    if (uint(i) < plan[7]) {
        uint code = cell_list[i];
        cell_marked[cell_key(ivec3(int(code & 1023u), int((code >> 10) & 1023u),
                                   int(code >> 20)))] = 0u;
    }
#else
#error "define PARTICLES, PLAN_MARK, MARK, PLAN_FIELD or CLEAR"
#endif
}
#endif
