// The compute force pass's copy of the density pass's results: (rho, p) of every particle
// into the w of its position and velocity (their buffers; the host then syncs the textures the
// force pass reads as images), so that its neighbour loop reads a neighbour in two loads.
// defines: LOCAL_SIZE=256
#if defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "compute_inc.glsl"
#pragma input vec2 u_density    // (rho, p)
#pragma buffer vec4 position    // rho into w
#pragma buffer vec4 velocity    // p into w
uniform int u_count;
void main() {
    int i = invocation();
    if (i >= u_count) {
        return;
    }
    vec2 rho_p = u_density[i];
    position[i].w = rho_p.x;
    velocity[i].w = rho_p.y;
}
#endif
