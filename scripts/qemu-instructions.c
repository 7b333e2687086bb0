/* Counts the guest instructions a program runs under qemu-user, from qemu's log of the blocks it
   translates and runs: each executed block ("Trace" line) adds the instructions its translation
   ("IN:" block) listed. scripts/aarch64-figures.sh counts with it the instructions docs/aarch64.md
   gives; by hand:

     cc -O2 -o /tmp/qemu-instructions scripts/qemu-instructions.c
     mkfifo /tmp/log && /tmp/qemu-instructions < /tmp/log &
     TOPOMAP_MAX_ISA=neon qemu-aarch64-static -d in_asm,exec,nochain -D /tmp/log \
         topomap -q extract --input SEQUENCE --weights WEIGHTS --output OUT --threads 1

   (nochain makes qemu log every block it enters, not only the first of a chain.) */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <stdint.h>
#define CAP (1u << 22)
static uint64_t keys[CAP]; static uint32_t vals[CAP];
static uint32_t *slot(uint64_t pc) {
    uint64_t h = (pc * 0x9E3779B97F4A7C15ull) >> 42;
    for (;; h = (h + 1) & (CAP - 1)) {
        if (keys[h] == pc || keys[h] == 0) { keys[h] = pc; return &vals[h]; }
    }
}
int main(void) {
    static char line[4096];
    uint64_t total = 0, tbs = 0, unknown = 0, start = 0; uint32_t n = 0; int in = 0;
    while (fgets(line, sizeof line, stdin)) {
        if (!strncmp(line, "IN:", 3)) { in = 1; n = 0; start = 0; continue; }
        if (in) {
            if (!strncmp(line, "0x", 2)) {
                uint64_t pc = strtoull(line, 0, 16);
                if (!n) start = pc;
                n++;
                continue;
            }
            if (n) *slot(start) = n;
            in = 0;
        }
        if (!strncmp(line, "Trace ", 6)) {
            char *p = strchr(line, '['); if (!p) continue;
            p = strchr(p, '/'); if (!p) continue;
            uint64_t pc = strtoull(p + 1, 0, 16);
            uint32_t c = *slot(pc);
            if (!c) unknown++;
            total += c; tbs++;
        }
    }
    printf("%llu instructions in %llu blocks (%llu blocks unknown)\n",
           (unsigned long long)total, (unsigned long long)tbs, (unsigned long long)unknown);
    return 0;
}
