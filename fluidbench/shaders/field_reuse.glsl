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
#include "reuse_inc.glsl"
#pragma input vec4 u_position
#pragma input vec2 u_density
#pragma input int u_ids            // particle id of each slot
#pragma buffer uint sample_list    // the samples to recompute
#pragma buffer uint plan           // REUSE_PLAN (stages/field.py): PLAN_* word offsets
#pragma buffer vec4 reference      // x, rho by particle id
#pragma buffer uint cell_marked    // by cell key
#pragma buffer uint sample_marked  // by sample
#pragma buffer uint cell_list      // x | y << 10 | z << 20
uniform int u_count;
uniform int u_samples;
uniform vec3 u_spacing;
uniform float u_eps;
uniform ivec3 u_box;  // samples per axis a cell's reach can span
const float REACH_MARGIN = 1.01;  // cells: one, and a little for rounding

void mark_cell(ivec3 c) {
    if (atomicExchange(cell_marked[cell_key(c)], 1u) == 0u) {
        cell_list[atomicAdd(plan[PLAN_CELLS_FILLING], 1u)] = uint(c.x | (c.y << 10) | (c.z << 20));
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
    if (reuse_changed(x, rho, was, u_eps)) {
        mark_cell(cell_of(x));
        mark_cell(cell_of(was.xyz));
        reference[id] = vec4(x, rho);
    }
#elif defined PLAN_MARK
    if (i > 0) {
        return;  // one invocation plans; the rest of its work group must not
    }
    plan[PLAN_MARK_GROUPS] = groups(plan[PLAN_CELLS_FILLING] * uint(u_box.y * u_box.z));
    plan[PLAN_MARK_GROUPS + 1] = 1u;
    plan[PLAN_MARK_GROUPS + 2] = 1u;
#elif defined MARK
    // one invocation per row (along x) of the samples within one cell of a listed cell c: a
    // corner8 or cell27 query from anywhere else cannot reach c (with a margin for rounding)
    int per_cell = u_box.y * u_box.z;
    int k = i / per_cell;
    if (uint(k) >= plan[PLAN_CELLS_FILLING]) {
        return;
    }
    uint code = cell_list[k];
    ivec3 c = ivec3(int(code & 1023u), int((code >> 10) & 1023u), int(code >> 20));
    vec3 reach_lo = (vec3(c) - REACH_MARGIN) * CELL_SIZE;
    vec3 reach_hi = (vec3(c) + 1.0 + REACH_MARGIN) * CELL_SIZE;
    int o = i - k * per_cell;
    // from the first sample (a cell's reach starts below 0 near the lower walls), so that the
    // u_box rows and columns (at most S) reach its last sample even in a grid of few cells
    ivec3 lo = max(ivec3(floor(reach_lo / u_spacing)), ivec3(0));
    ivec3 node = ivec3(lo.x, lo.y + o % u_box.y, lo.z + o / u_box.y);
    for (int step = 0; step < u_box.x; ++step, ++node.x) {
        vec3 x = vec3(node) * u_spacing;
        if (any(lessThan(node, ivec3(0))) || any(greaterThanEqual(node, ivec3(u_samples)))
            || any(lessThan(x, reach_lo)) || any(greaterThan(x, reach_hi))) {
            continue;
        }
        int s = node.x + u_samples * (node.y + u_samples * node.z);
        if (atomicExchange(sample_marked[s], 1u) == 0u) {
            sample_list[atomicAdd(plan[PLAN_SAMPLES_FILLING], 1u)] = uint(s);
        }
    }
#elif defined PLAN_FIELD
    if (i > 0) {
        return;  // one invocation plans; the rest of its work group must not
    }
    uint listed = plan[PLAN_SAMPLES_FILLING];
    uint cells = plan[PLAN_CELLS_FILLING];
    plan[PLAN_FIELD_GROUPS] = groups(listed);
    plan[PLAN_FIELD_GROUPS + 1] = 1u;
    plan[PLAN_FIELD_GROUPS + 2] = 1u;
    plan[PLAN_SAMPLES] = listed;
    plan[PLAN_CLEAR_GROUPS] = groups(max(listed, cells));
    plan[PLAN_CLEAR_GROUPS + 1] = 1u;
    plan[PLAN_CLEAR_GROUPS + 2] = 1u;
    plan[PLAN_CELLS] = cells;
    plan[PLAN_CELLS_FILLING] = 0u;
    plan[PLAN_SAMPLES_FILLING] = 0u;
#elif defined CLEAR
    if (uint(i) < plan[PLAN_SAMPLES]) {
        sample_marked[sample_list[i]] = 0u;
    }
    if (uint(i) < plan[PLAN_CELLS]) {
        uint code = cell_list[i];
        cell_marked[cell_key(ivec3(int(code & 1023u), int((code >> 10) & 1023u),
                                   int(code >> 20)))] = 0u;
    }
#else
#error "define PARTICLES, PLAN_MARK, MARK, PLAN_FIELD or CLEAR"
#endif
}
#endif
