/* A whole swarm step in C from actor.h alone, for tests/c_header.rs: reads actor.bin and a file
 * of inputs (n * obs_dim observations, then the n * n adjacency, f32 little-endian), checks the
 * blob's size and checksum, and prints every logit's bits, one agent per line. Written for the
 * 4-layer networks `sbppo export` writes. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "actor.h"

#define N SBPPO_ACTOR_N_AGENTS
#define D SBPPO_ACTOR_OBS_DIM
#define H SBPPO_ACTOR_HIDDEN
#define K SBPPO_ACTOR_N_ACTIONS

static unsigned char *slurp(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    *len = (size_t)ftell(f);
    fseek(f, 0, SEEK_SET);
    unsigned char *p = malloc(*len);
    if (fread(p, 1, *len, f) != *len) return NULL;
    fclose(f);
    return p;
}

int main(int argc, char **argv) {
    size_t blen, ilen;
    unsigned char *blob = argc > 2 ? slurp(argv[1], &blen) : NULL;
    unsigned char *in = argc > 2 ? slurp(argv[2], &ilen) : NULL;
    if (!blob || !in || blen != SBPPO_ACTOR_BLOB_BYTES || ilen != 4 * (N * D + N * N)) return 2;
    uint64_t stored;
    memcpy(&stored, blob + SBPPO_ACTOR_CHECKSUM_OFFSET, 8);
    if (memcmp(blob, SBPPO_ACTOR_MAGIC, 8) != 0 || stored != SBPPO_ACTOR_CHECKSUM ||
        sbppo_actor_fnv1a(blob, SBPPO_ACTOR_CHECKSUM_OFFSET) != stored)
        return 3;
    const float *w = (const float *)(blob + SBPPO_ACTOR_DATA_OFFSET); /* malloc aligns */
    const float *obs = (const float *)in, *adj = obs + N * D;
    static float h[N][H], mixed[H], a[SBPPO_ACTOR_MAX_WIDTH], logits[K];
    unsigned deg[N];
    for (unsigned i = 0; i < N; i++) {
        sbppo_actor_dense(w + SBPPO_ACTOR_L0_W, w + SBPPO_ACTOR_L0_B, obs + i * D, a,
                          SBPPO_ACTOR_L0_INPUTS, SBPPO_ACTOR_L0_OUTPUTS, SBPPO_ACTOR_L0_ACT);
        sbppo_actor_dense(w + SBPPO_ACTOR_L1_W, w + SBPPO_ACTOR_L1_B, a, h[i],
                          SBPPO_ACTOR_L1_INPUTS, SBPPO_ACTOR_L1_OUTPUTS, SBPPO_ACTOR_L1_ACT);
        deg[i] = 0;
        for (unsigned j = 0; j < N; j++) deg[i] += adj[i * N + j] == 1.0f;
    }
    for (unsigned i = 0; i < N; i++) {
        const float *x = h[i];
        if (SBPPO_ACTOR_GRAPH) {
            memset(mixed, 0, sizeof mixed);
            for (unsigned j = 0; j < N; j++) {
                if (adj[i * N + j] != 1.0f) continue;
                float p = sbppo_actor_mix_weight(i == j, deg[i], deg[j]);
                for (unsigned r = 0; r < H; r++) mixed[r] = fmaf(h[j][r], p, mixed[r]);
            }
            x = mixed;
        }
        sbppo_actor_dense(w + SBPPO_ACTOR_L2_W, w + SBPPO_ACTOR_L2_B, x, a,
                          SBPPO_ACTOR_L2_INPUTS, SBPPO_ACTOR_L2_OUTPUTS, SBPPO_ACTOR_L2_ACT);
        sbppo_actor_dense(w + SBPPO_ACTOR_L3_W, w + SBPPO_ACTOR_L3_B, a, logits,
                          SBPPO_ACTOR_L3_INPUTS, SBPPO_ACTOR_L3_OUTPUTS, SBPPO_ACTOR_L3_ACT);
        for (unsigned k = 0; k < K; k++) {
            uint32_t bits;
            memcpy(&bits, &logits[k], 4);
            printf(k + 1 < K ? "%08x " : "%08x\n", bits);
        }
    }
    return 0;
}
