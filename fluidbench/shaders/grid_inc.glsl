// The uniform grid of CELLS space cells over the domain (the report's C^3 bins).
// Positions on the GPU are relative to domain.min, so keys stay exact far from the origin.
ivec3 cell_of(vec3 p) {
    return clamp(ivec3(floor(p / CELL_SIZE)), ivec3(0), CELLS - 1);
}

// A cell's linear index, whatever the keys: what field reuse's arrays of cells are indexed by.
int cell_index(ivec3 c) {
    return c.x + CELLS.x * (c.y + CELLS.y * c.z);
}

#if KEY_MORTON
// Z-order: spread the low 10 bits of v so two zero bits separate each of them.
uint spread_bits(uint v) {
    v &= 0x3ffu;
    v = (v | (v << 16)) & 0x030000ffu;
    v = (v | (v << 8)) & 0x0300f00fu;
    v = (v | (v << 4)) & 0x030c30c3u;
    v = (v | (v << 2)) & 0x09249249u;
    return v;
}
int cell_key(ivec3 c) {
    return int(spread_bits(uint(c.x)) | (spread_bits(uint(c.y)) << 1)
               | (spread_bits(uint(c.z)) << 2));
}
#else
int cell_key(ivec3 c) {
    return cell_index(c);
}
#endif
