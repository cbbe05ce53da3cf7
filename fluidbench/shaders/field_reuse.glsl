#version 310 es
// Field reuse (the report's conclusion): recompute only the samples whose neighbourhood
// changed since the field was last computed there.  PARTICLES compares every particle with
// what it was when it last counted as changed (position, and density as a length h d rho/rho0,
// kept per particle id because slots change every sort); one that changed by more than u_eps
// marks dirty the cell it is in and the cell it was in, and becomes its own new reference.
// SAMPLES marks a sample for update when a cell its query visits is dirty; a sample none of
// whose cells holds a particle is unreachable and set to zero here, without a query.  The
// marked samples are scanned and listed (COMPACT), PLAN sizes the indirect dispatch of the
// field's compute twin over the list, and CLEAR resets the dirty cells.  With u_eps = 0 every
// change counts, so every sample that a changed particle can reach is recomputed: the result
// is the full recomputation's.
// defines: LOCAL_SIZE=256 SAMPLES=1
#if defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
#include "compute_inc.glsl"
layout(std430, binding = 0) readonly buffer Position { vec4 u_position[]; };
layout(std430, binding = 1) readonly buffer Density { vec2 u_density[]; };
layout(std430, binding = 2) readonly buffer CellStart { int u_cell_start[]; };
layout(std430, binding = 3) buffer Field { vec4 field[]; };
layout(std430, binding = 4) buffer Samples { uint sample_list[]; };
layout(std430, binding = 5) buffer Plan { uint plan[]; };  // groups x y z, samples
layout(std430, binding = 6) readonly buffer Ids { int u_ids[]; };
layout(std430, binding = 7) buffer Reference { vec4 reference[]; };  // x, rho by particle id
layout(std430, binding = 8) buffer Dirty { uint dirty[]; };  // by cell key
layout(std430, binding = 9) buffer Marks { uint marks[]; };  // by sample, then scanned
uniform int u_count;
uniform int u_samples;
uniform vec3 u_spacing;
uniform float u_eps;
#include "query_inc.glsl"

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
        dirty[cell_key(cell_of(x))] = 1u;
        dirty[cell_key(cell_of(was.xyz))] = 1u;
        reference[id] = vec4(x, rho);
    }
#elif defined SAMPLES
    if (i >= u_count) {
        if (i == u_count) {
            marks[i] = 0u;
        }
        return;
    }
    int s = u_samples;
    ivec3 node = ivec3(i % s, (i / s) % s, i / (s * s));
    ivec3 lo;
    ivec3 hi;
    query_range(vec3(node) * u_spacing, lo, hi);
    bool changed = false;
    bool reachable = false;
    for (int z = lo.z; z <= hi.z; ++z) {
        for (int y = lo.y; y <= hi.y; ++y) {
            for (int xc = lo.x; xc <= hi.x; ++xc) {
                int key = cell_key(ivec3(xc, y, z));
                changed = changed || dirty[key] != 0u;
                reachable = reachable || u_cell_start[key + 1] > u_cell_start[key];
            }
        }
    }
    if (changed && !reachable) {
        field[i] = vec4(0.0);
    }
    marks[i] = changed && reachable ? 1u : 0u;
#elif defined COMPACT
    if (i >= u_count) {
        return;
    }
    if (marks[i + 1] != marks[i]) {
        sample_list[marks[i]] = uint(i);
    }
#elif defined PLAN
    plan[3] = marks[u_count];
    plan[0] = (plan[3] + uint(LOCAL_SIZE) - 1u) / uint(LOCAL_SIZE);
    plan[1] = 1u;
    plan[2] = 1u;
#elif defined CLEAR
    if (i < u_count) {
        dirty[i] = 0u;
    }
#else
#error "define PARTICLES, SAMPLES, COMPACT, PLAN or CLEAR"
#endif
}
#endif
