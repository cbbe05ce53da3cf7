#version 310 es
// Stage 6 (report section 2.2, second pass): pressure (spiky gradient), viscosity (viscosity
// Laplacian), Monaghan's artificial viscosity and gravity, then semi-implicit Euler and the
// solid walls.  The artificial term is there because the Mueller kernels are not variational
// (poly6 density, spiky pressure gradient): a weakly compressible fluid gains energy from them
// that the physical viscosity alone does not remove (measured: a resting pool heats up).
//
// Walls: their mirrored fluid pushes with the particle's own pressure (walls_inc.glsl); a
// particle that would still cross a wall is put back on it and loses its outward normal
// velocity (times RESTITUTION), so no particle ever leaves the domain.  The compute twin
// (backend = "compute") is the same code.
// defines: LOCAL_SIZE=256
#if defined VERTEX_SHADER || defined COMPUTE_SHADER
precision highp float;
precision highp int;
#include "common_inc.glsl"
#include "grid_inc.glsl"
#if defined COMPUTE_SHADER
#include "compute_inc.glsl"
layout(std430, binding = 0) readonly buffer Position { vec4 u_position[]; };
layout(std430, binding = 1) readonly buffer Velocity { vec4 u_velocity[]; };
layout(std430, binding = 2) readonly buffer Density { vec2 u_density[]; };
layout(std430, binding = 3) readonly buffer CellStart { int u_cell_start[]; };
layout(std430, binding = 4) writeonly buffer NewPosition { vec4 new_position[]; };
layout(std430, binding = 5) writeonly buffer NewVelocity { vec4 new_velocity[]; };
#if ADAPTIVE_DT
layout(std430, binding = 6) readonly buffer Clock { vec4 u_clock[]; };
#endif
uniform int u_count;
#else
uniform highp sampler2D u_position;
uniform highp sampler2D u_velocity;
uniform highp sampler2D u_density;
uniform highp isampler2D u_cell_start;
#if ADAPTIVE_DT
uniform highp sampler2D u_clock;  // (dt, ...): dt = "cfl", chosen on the GPU (step_clock.glsl)
#endif
out vec4 v_position;
out vec4 v_velocity;
#endif
#if !ADAPTIVE_DT
uniform float u_dt;
#endif
#include "query_inc.glsl"
#include "walls_inc.glsl"
void main() {
    ELEMENT_INDEX(i, u_count);
    vec3 p = AT(u_position, i).xyz;
    vec3 v = AT(u_velocity, i).xyz;
    vec2 rp = AT(u_density, i).xy;
    vec3 f_pressure = vec3(0.0);
    vec3 f_viscosity = vec3(0.0);
    vec3 a_artificial = vec3(0.0);
    FOR_EACH_CANDIDATE(p, j) {
        vec3 d = p - AT(u_position, j).xyz;
        float r2 = dot(d, d);
        // r = 0 (i itself, or a coincident particle): the spiky gradient's
        // direction is undefined and the viscosity term is zero for i itself.
        if (r2 < H * H && r2 > 0.0) {
            float r = sqrt(r2);
            float q = 1.0 - r / H;
            vec2 rpj = AT(u_density, j).xy;
            // the symmetric form a = -sum m (p_i / rho_i^2 + p_j / rho_j^2) grad W_spiky
            // (Monaghan 1992), times rho_i here.  Mueller's (p_i + p_j) / (2 rho_j) is
            // as symmetric but estimates half the pressure gradient in the fluid's interior,
            // so a column must build twice rho0 g depth to stand (measured: 2.2x).
            f_pressure += (MASS * rp.x * (rp.y / (rp.x * rp.x) + rpj.y / (rpj.x * rpj.x)))
                          * SPIKY_COEF
                          * q * q * (d / r);
#if USE_VISCOSITY || USE_ARTIFICIAL_VISCOSITY
            vec3 vj = AT(u_velocity, j).xyz;
#endif
#if USE_VISCOSITY
            f_viscosity += (MASS / rpj.x) * VISC_COEF * q * (vj - v);
#endif
#if USE_ARTIFICIAL_VISCOSITY
            // Monaghan 1992: Pi = -alpha c mu / rho_mean for approaching pairs
            float vr = dot(v - vj, d);
            if (vr < 0.0) {
                float mu = H * vr / (r2 + 0.01 * H * H);
                float pi_ij = -ARTIFICIAL_VISCOSITY * SOUND_SPEED * mu
                              / (0.5 * (rp.x + rpj.x));
                a_artificial += (MASS * pi_ij * SPIKY_COEF * q * q) * (d / r);
            }
#endif
        }
    }
    // mirrored wall fluid: p_j = p_i, rho_j = rho_i in the symmetric pressure term
    f_pressure += (2.0 * rp.y / rp.x) * walls_gradient(p);
    vec3 a = (f_pressure + VISCOSITY * f_viscosity) / rp.x + a_artificial;
#if USE_GRAVITY
    a += GRAVITY;
#endif
#if ADAPTIVE_DT
    float dt = AT(u_clock, 0).x;
#else
    float dt = u_dt;
#endif
    v += dt * a;
    p += dt * v;
    vec3 clamped = clamp(p, vec3(0.0), EXTENT);
    bvec3 low = lessThan(p, vec3(0.0));
    bvec3 high = greaterThan(p, EXTENT);
    for (int axis = 0; axis < 3; ++axis) {
        if ((low[axis] && v[axis] < 0.0) || (high[axis] && v[axis] > 0.0)) {
            v[axis] *= -RESTITUTION;
        }
    }
#if defined COMPUTE_SHADER
    new_position[i] = vec4(clamped, 0.0);
    new_velocity[i] = vec4(v, 0.0);
#else
    v_position = vec4(clamped, 0.0);
    v_velocity = vec4(v, 0.0);
#endif
}
#endif
