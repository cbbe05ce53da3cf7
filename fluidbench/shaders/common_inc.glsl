// Shared by every pass: where element i of an array lives in its 2D texture.
// Arrays are TEX_WIDTH (a power of two, the GLES 3.x minimum texture size) texels wide.
ivec2 texel(int i) {
    return ivec2(i & (TEX_WIDTH - 1), i >> TEX_SHIFT);
}
