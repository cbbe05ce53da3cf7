// Scalar field (report section 2.3): one invocation per node-centred sample (S^3 in all), each
// doing the scene's neighbourhood query over the sorted particles and accumulating the colour
// field phi(x) = sum_j (m / rho_j) W_poly6(|x - x_j|, h) and its gradient in the same pass.
// The compute twin (beyond the report) is the same code: over every sample (the compute
// backend's full field) or, with SAMPLE_LIST, over the samples field_reuse.glsl listed.
// With FLUID_BOUNDS ([surface] bounds = "fluid") the samples beyond h of the fluid's box
// skip the query.  With PHI_ONLY ([surface] normals = "differences") a sample is phi alone:
// the gradient is neither summed nor stored (a quarter of the bytes, which a phone GPU's
// bandwidth feels), and marching cubes takes it by central differences of phi.
// With REUSE (field reuse in vertex passes, stages/field.py FieldReuseVertex) a sample that
// no changed particle can reach keeps the value the last evaluation left it, after reading
// at most eight cells of reuse_near.glsl's; the rest are computed as ever.
// defines: LOCAL_SIZE=256 SAMPLE_LIST=1 FLUID_BOUNDS=1
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
#ifndef FLUID_BOUNDS
#define FLUID_BOUNDS 0
#endif
#ifndef PHI_ONLY
#define PHI_ONLY 0
#endif
#ifndef REUSE
#define REUSE 0
#endif
#if PHI_ONLY
#define SAMPLE float
#else
#define SAMPLE vec4
#endif
// sample positions stay highp, so a sample's cells are the ones its query names
#include "surface_precision_inc.glsl"
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
#pragma input vec4 u_position      // sorted particles
#pragma input vec2 u_density       // (rho, p)
#pragma input int u_cell_start
#if FLUID_BOUNDS
#pragma input vec4 u_bounds        // the particles' box: min xyz, max xyz
#endif
#if REUSE
#pragma input uint u_near vertex   // by cell: 1 where a cell within one cell of it was marked
#pragma input SAMPLE u_previous vertex  // this field as the last evaluation left it
uniform bool u_all;                // compute every sample (the first evaluation)
#endif
#pragma output SAMPLE field        // (phi, grad phi) or phi alone, per sample
#if defined COMPUTE_SHADER
#include "compute_inc.glsl"
#if SAMPLE_LIST
#pragma input uint sample_list     // the samples field_reuse.glsl listed
#pragma input uint plan            // field reuse's plan (PLAN_SAMPLES: how many)
#endif
uniform int u_count;
#endif
uniform int u_samples;
uniform highp vec3 u_spacing;
#include "query_inc.glsl"

highp vec3 sample_position(int sample_index) {
    int s = u_samples;
    ivec3 node = ivec3(sample_index % s, (sample_index / s) % s, sample_index / (s * s));
    return vec3(node) * u_spacing;
}

#if REUSE
const float REACH_MARGIN = 1.01;  // cells: one, and a little for rounding (field_reuse.glsl)

// Whether a cell whose reach holds x was marked: per axis the cells c with
// c - REACH_MARGIN <= x / CELL_SIZE <= c + 1 + REACH_MARGIN (field_reuse.glsl's MARK lists
// the same samples) are p .. q, three or four of them, or fewer at the grid's edge.  u_near
// at c covers c - 1 .. c + 1 (within the grid), so the centres p + 1 .. q - 1 cover p .. q
// exactly; where the edge leaves fewer than three, one centre does: the first cell where p is
// it, else the last.  At most two centres an axis: eight reads.
int cover_lo(int p, int q, int cells) {
    return q - p >= 2 ? p + 1 : (p == 0 ? 0 : cells - 1);
}

int cover_hi(int p, int q, int cells) {
    return q - p >= 2 ? q - 1 : (p == 0 ? 0 : cells - 1);
}

bool reached(highp vec3 x) {
    highp vec3 u = x / CELL_SIZE;
    ivec3 p = max(ivec3(ceil(u - (1.0 + REACH_MARGIN))), ivec3(0));
    ivec3 q = min(ivec3(floor(u + REACH_MARGIN)), CELLS - 1);
    ivec3 lo = ivec3(cover_lo(p.x, q.x, CELLS.x), cover_lo(p.y, q.y, CELLS.y),
                     cover_lo(p.z, q.z, CELLS.z));
    ivec3 hi = ivec3(cover_hi(p.x, q.x, CELLS.x), cover_hi(p.y, q.y, CELLS.y),
                     cover_hi(p.z, q.z, CELLS.z));
    for (int z = lo.z; z <= hi.z; ++z) {
        for (int y = lo.y; y <= hi.y; ++y) {
            for (int cx = lo.x; cx <= hi.x; ++cx) {
                if (texelFetch(u_near, texel(cell_index(ivec3(cx, y, z))), 0).x != 0u) {
                    return true;
                }
            }
        }
    }
    return false;
}
#endif

SAMPLE field_at_sample(int sample_index) {
    highp vec3 x = sample_position(sample_index);
#if FLUID_BOUNDS
    // bounds = "fluid": a sample beyond h of the particles' box (fluid_bounds.glsl) has no
    // particle within h, so its phi and gradient are exactly 0 and its query is skipped; the
    // 0.1 % keeps float rounding of the box from skipping a sample a particle still reaches
    vec3 reach = vec3(1.001 * H);
    if (any(lessThan(x, AT(u_bounds, 0).xyz - reach))
            || any(greaterThan(x, AT(u_bounds, 1).xyz + reach))) {
        return SAMPLE(0.0);
    }
#endif
    float phi = 0.0;
#if !PHI_ONLY
    vec3 grad = vec3(0.0);
#endif
    FOR_EACH_CANDIDATE(x, j) {
        vec3 d = x - AT(u_position, j).xyz;
        float q2 = dot(d, d) * (1.0 / (H * H));
        if (q2 < 1.0) {
            float volume = 1.0 / AT(u_density, j).x;
            float w = 1.0 - q2;
            phi += volume * w * w * w;
#if !PHI_ONLY
            grad += (volume * w * w) * d;
#endif
        }
    }
    // the constants are applied once, outside the loop: fewer roundings, same as the reference;
    // at highp, since m times the poly6 coefficient (5e10 at h = 0.04) is beyond fp16's range
    highp float phi_sum = phi;
#if PHI_ONLY
    return MASS * POLY6_COEF * phi_sum;
#else
    highp vec3 grad_sum = grad;
    return vec4(MASS * POLY6_COEF * phi_sum, (-6.0 * MASS * POLY6_COEF / (H * H)) * grad_sum);
#endif
}

void main() {
#if defined COMPUTE_SHADER
    int i = invocation();
#if SAMPLE_LIST
    if (uint(i) >= plan[PLAN_SAMPLES]) {
        return;
    }
    int sample_index = int(sample_list[i]);
#else
    if (i >= u_count) {
        return;
    }
    int sample_index = i;
#endif
    store_field(sample_index, field_at_sample(sample_index));
#else
#if REUSE
    if (!u_all && !reached(sample_position(gl_VertexID))) {
#if PHI_ONLY
        store_field(gl_VertexID, AT(u_previous, gl_VertexID).x);
#else
        store_field(gl_VertexID, AT(u_previous, gl_VertexID));
#endif
        return;
    }
#endif
    store_field(gl_VertexID, field_at_sample(gl_VertexID));
#endif
}
#endif
