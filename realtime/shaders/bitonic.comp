#version 430
// Bitonic sort of (key, value) pairs on the GPU, ascending keys (Batcher 1968), n a power of
// two >= 1024. mode 2: sort each block of 1024 in shared memory (all stages k <= 1024);
// mode 0: one global compare-exchange step (k, j) for j >= 1024; mode 1: the steps
// j = 512 .. 1 of stage k inside each block.
layout(local_size_x = 512) in;
layout(std430, binding = 2) buffer KeyBuf { float keys[]; };
layout(std430, binding = 1) buffer ValBuf { uint vals[]; };
uniform int mode;
uniform uint k_stage;
uniform uint j_step;
uniform int groups_x;
shared float sk[1024];
shared uint sv[1024];

void local_step(uint base, uint t, uint k, uint j) {
    uint i = 2u * j * (t / j) + (t % j), l = i + j;
    bool asc = ((base + i) & k) == 0u;
    if ((sk[i] > sk[l]) == asc) {
        float a = sk[i]; sk[i] = sk[l]; sk[l] = a;
        uint b = sv[i]; sv[i] = sv[l]; sv[l] = b;
    }
}

void main() {
    uint grp = gl_WorkGroupID.x + gl_WorkGroupID.y * uint(groups_x);
    uint t = gl_LocalInvocationID.x;
    if (mode == 0) {
        uint p = grp * 512u + t;                         // pair number
        uint j = j_step, i = 2u * j * (p / j) + (p % j), l = i + j;
        bool asc = (i & k_stage) == 0u;
        float ki = keys[i], kl = keys[l];
        if ((ki > kl) == asc) {
            keys[i] = kl; keys[l] = ki;
            uint b = vals[i]; vals[i] = vals[l]; vals[l] = b;
        }
        return;
    }
    uint base = grp * 1024u;
    sk[t] = keys[base + t]; sk[t + 512u] = keys[base + t + 512u];
    sv[t] = vals[base + t]; sv[t + 512u] = vals[base + t + 512u];
    barrier();
    if (mode == 2) {
        for (uint k = 2u; k <= 1024u; k <<= 1u)
            for (uint j = k >> 1u; j > 0u; j >>= 1u) { local_step(base, t, k, j); barrier(); }
    } else {
        for (uint j = 512u; j > 0u; j >>= 1u) { local_step(base, t, k_stage, j); barrier(); }
    }
    keys[base + t] = sk[t]; keys[base + t + 512u] = sk[t + 512u];
    vals[base + t] = sv[t]; vals[base + t + 512u] = sv[t + 512u];
}
