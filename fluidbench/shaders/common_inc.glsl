// Shared by every pass: where element i of an array lives in its 2D texture.
// Arrays are TEX_WIDTH (a power of two, the GLES 3.x minimum texture size) texels wide.
ivec2 texel(int i) {
    return ivec2(i & (TEX_WIDTH - 1), i >> TEX_SHIFT);
}

// Element i of an array: a texel of its texture in the vertex-shader passes (the report's
// GLES 3.0 path), an element of its storage buffer in their compute-shader twins (the
// compute backend), which declare the arrays as buffer blocks under the same names.
#if defined COMPUTE_SHADER
#define AT(array, i) array[i]
#else
#define AT(array, i) texelFetch(array, texel(i), 0)
#endif

// FETCH(array, i): the same for an array a neighbour loop reads once per candidate, which a
// compute twin declares as a read-only image of the array's texture: llvmpipe loads an image
// for all its SIMD lanes at once, a storage buffer lane by lane in a scalar loop (measured on
// the density pass: half the time).
#if defined COMPUTE_SHADER
#define FETCH(array, i) imageLoad(array, texel(i))
#else
#define FETCH(array, i) texelFetch(array, texel(i), 0)
#endif

// ELEMENT_INDEX(i, count) declares the element an invocation works on: gl_VertexID in a
// vertex pass (it draws exactly count points), the global invocation in a compute twin, which
// returns when it lies past count (the last work group overhangs).
#if defined COMPUTE_SHADER
#define ELEMENT_INDEX(I, COUNT) int I = invocation(); if (I >= COUNT) { return; }
#else
#define ELEMENT_INDEX(I, COUNT) int I = gl_VertexID;
#endif
