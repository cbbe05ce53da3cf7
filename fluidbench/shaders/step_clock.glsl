// Step control, after each step (one invocation): the clock (dt of the next step, simulated
// time, first step that broke the CFL bound, max speed then).
//
// Fixed dt: a step whose max speed exceeds what dt resolves, lambda h / dt - c, has broken
// the CFL bound.  dt = "cfl" (ADAPTIVE_DT): the next dt is lambda h / (c + max |v|), capped
// by the viscous and the body-force bound (DT_MAX), so only a non-finite speed can break
// it.  The first such step is kept (the run is stopped when the host next reads the clock);
// a non-finite speed is recorded as -1.
#if defined VERTEX_SHADER
precision highp float;
precision highp int;
#pragma input vec2 u_speed   // top of the reduction: (max |v|, non-finite count)
#pragma input vec4 u_clock   // previous clock
#pragma output vec4 clock
uniform float u_dt;
uniform float u_step;  // the step just taken, counted from 1
void main() {
    vec2 s = texelFetch(u_speed, ivec2(0), 0).xy;
    vec4 clock = texelFetch(u_clock, ivec2(0), 0);
    bool bad = s.y > 0.0;
#if ADAPTIVE_DT
    float dt_next = min(CFL * H / (SOUND_SPEED + s.x), DT_MAX);
    bool broken = bad;
#else
    float dt_next = u_dt;
    bool broken = bad || s.x > CFL * H / u_dt - SOUND_SPEED;
#endif
    bool first = clock.z < 0.0 && broken;
    store_clock(0, vec4(dt_next, clock.y + clock.x, first ? u_step : clock.z,
                        first ? (bad ? -1.0 : s.x) : clock.w));
}
#endif
