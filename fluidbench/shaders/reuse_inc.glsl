// Field reuse's measure of a particle's change since it last counted as changed (its
// reference): its displacement, or h times its relative density change, a length either way.
// One definition for both forms (field_reuse.glsl's compute kernels; reuse_scatter.glsl and
// reuse_reference.glsl in vertex passes), so both count the same particles as changed.
bool reuse_changed(highp vec3 x, highp float rho, highp vec4 was, highp float eps) {
    return max(distance(x, was.xyz), H * abs(rho - was.w) / RHO0) > eps;
}
