// Scalar field (report section 2.3): one invocation per node-centred sample (S^3 in all), each
// doing the scene's neighbourhood query over the sorted particles and accumulating the colour
// field phi(x) = sum_j (m / rho_j) W_poly6(|x - x_j|, h) and its gradient in the same pass.
// The compute twin (beyond the report) is the same code: over every sample (the compute
// backend's full field) or, with SAMPLE_LIST, over the samples field_reuse.glsl listed.
// With FLUID_BOUNDS ([surface] bounds = "fluid") the samples beyond h of the fluid's box
// skip the query.  With PHI_ONLY ([surface] normals = "differences") a sample is phi alone:
// the gradient is neither summed nor stored (a quarter of the bytes, which a phone GPU's
// bandwidth feels), and marching cubes takes it by central differences of phi.
// defines: LOCAL_SIZE=256 SAMPLE_LIST=1 FLUID_BOUNDS=1
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
#ifndef FLUID_BOUNDS
#define FLUID_BOUNDS 0
#endif
#ifndef PHI_ONLY
#define PHI_ONLY 0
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

SAMPLE field_at_sample(int sample_index) {
    int s = u_samples;
    ivec3 node = ivec3(sample_index % s, (sample_index / s) % s, sample_index / (s * s));
    highp vec3 x = vec3(node) * u_spacing;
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
    store_field(gl_VertexID, field_at_sample(gl_VertexID));
#endif
}
#endif
