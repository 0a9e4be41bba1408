// GLSL twin of mi_shellnoise/model/hashing.py (PCG-RXS-M-XS, Jarzynski and Olano 2020):
// uint arithmetic wraps mod 2^32 as numpy's uint32; golden values pinned by
// tests/test_realtime_gpu_impulses.py.
uint pcg(uint v) {
    uint s = v * 747796405u + 2891336453u;
    uint w = ((s >> ((s >> 28u) + 4u)) ^ s) * 277803737u;
    return (w >> 22u) ^ w;
}
uint cell_key(ivec3 c, uint seed) {
    uint h = pcg(seed);
    h = pcg(h + uint(c.x));        // uint(int): the two's complement bits
    h = pcg(h + uint(c.y));
    return pcg(h + uint(c.z));
}
uint rand_u32(uint key, uint n) { return pcg(key ^ pcg(n)); }
// key of layer s of a cell (one record per surface layer): the cell's key for s = 0
uint layer_key(uint key, uint s) { return s == 0u ? key : rand_u32(key, 2147483648u + s); }
float rand01(uint x) { return float(x >> 8u) * (1.0 / 16777216.0); }   // exact in float32
