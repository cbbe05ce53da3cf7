// Field reuse in vertex passes: every particle's reference, the position and density it had
// when it last counted as changed (reuse_inc.glsl), by slot (the reorder gathers the
// references with the particles, gather.glsl).  The one place a particle is judged changed:
// the cells' marks (reuse_scatter.glsl) follow the references this pass renewed.  u_all
// (the first evaluation, when every sample is computed) makes every particle's present state
// its reference.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "reuse_inc.glsl"
#pragma input vec4 u_position
#pragma input vec2 u_density
#pragma input vec4 u_reference     // by slot: x and rho when the particle last changed
#pragma output vec4 reference      // the same, after this evaluation
uniform float u_eps;
uniform bool u_all;
void main() {
    int k = gl_VertexID;
    vec4 now = vec4(texelFetch(u_position, texel(k), 0).xyz, texelFetch(u_density, texel(k), 0).x);
    vec4 was = texelFetch(u_reference, texel(k), 0);
    store_reference(k, (u_all || reuse_changed(now.xyz, now.w, was, u_eps)) ? now : was);
}
#endif
