// The float precision of the surface passes (the scalar field and marching cubes): the scene's
// gpu.precision, defined by kernels.shader_defines where it is mediump (fp16 on phone GPUs and
// on llvmpipe); highp otherwise.
#ifndef SURFACE_PRECISION
#define SURFACE_PRECISION highp
#endif
precision SURFACE_PRECISION float;
