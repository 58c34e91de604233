#!/usr/bin/env bash
# Guest instruction count of an aarch64 binary under qemu-aarch64 (qemu has
# no timing model, so executed instructions are the speed measure there).
#   tools/qemu-insns.sh BINARY [ARGS...]
# Prints the count (one integer) on stdout; the program's own stdout goes to
# stderr, its exit status is kept. Counts every vCPU (thread) together, so
# pass e.g. `--test-threads=1` to test binaries for a stable number.
# The counting is a tiny TCG plugin (plugin API v1, as in qemu 4.2 .. 8.x;
# Debian's qemu-user ships no contrib plugins), compiled with the host `cc`
# on first use: it adds each translation block's instruction count, inline,
# every time the block executes.
# With QEMU_INSNS_TBS=FILE it also writes, per translated block, a line
# `VADDR INSNS` (hex guest address, instructions executed in it) to FILE,
# and qemu's `-d page` log (the load address, `start_code`) to FILE.page:
# tools/qemu-insns-profile.py turns them into instructions per function.
# Env: QEMU (qemu-aarch64), QEMU_CPU (max), QEMU_SYSROOT (/usr/aarch64-linux-gnu),
#      QEMU_INSNS_CACHE (where the plugin is built, ~/.cache/fourd).
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: $0 BINARY [ARGS...]" >&2; exit 2; }
qemu="${QEMU:-qemu-aarch64}"
cache="${QEMU_INSNS_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/fourd}"
plugin="$cache/libfourd-insns.so"
mkdir -p "$cache"
if [ ! -f "$plugin" ] || [ "$0" -nt "$plugin" ]; then
  src="$(mktemp --suffix=.c)"
  cat >"$src" <<'EOF'
#include <stdint.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
/* The few declarations of qemu's include/qemu/qemu-plugin.h (API v1). */
typedef uint64_t qemu_plugin_id_t;
struct qemu_plugin_tb;
enum qemu_plugin_op { QEMU_PLUGIN_INLINE_ADD_U64 };
typedef void (*tb_trans_cb)(qemu_plugin_id_t, struct qemu_plugin_tb *);
typedef void (*udata_cb)(qemu_plugin_id_t, void *);
extern void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t, tb_trans_cb);
extern void qemu_plugin_register_vcpu_tb_exec_inline(struct qemu_plugin_tb *,
                                                     enum qemu_plugin_op, void *, uint64_t);
extern void qemu_plugin_register_atexit_cb(qemu_plugin_id_t, udata_cb, void *);
extern size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb *);
extern uint64_t qemu_plugin_tb_vaddr(const struct qemu_plugin_tb *);
__attribute__((visibility("default"))) int qemu_plugin_version = 1;

static uint64_t insns;
static char out[4096], tbs[4096];

/* Per-block counters (only with tbs=FILE): a chunked list, never moved,
 * so the inline adds may point into it. Blocks translated again get a
 * second entry; the reader adds them up. */
struct tb_count { uint64_t vaddr, insns; };
#define CHUNK 65536
struct chunk { struct chunk *next; size_t used; struct tb_count e[CHUNK]; };
static struct chunk *chunks;

static void tb_trans(qemu_plugin_id_t id, struct qemu_plugin_tb *tb) {
    (void)id;
    uint64_t n = qemu_plugin_tb_n_insns(tb);
    qemu_plugin_register_vcpu_tb_exec_inline(tb, QEMU_PLUGIN_INLINE_ADD_U64, &insns, n);
    if (!tbs[0]) return;
    if (!chunks || chunks->used == CHUNK) {
        struct chunk *c = calloc(1, sizeof *c);
        if (!c) return;
        c->next = chunks;
        chunks = c;
    }
    struct tb_count *e = &chunks->e[chunks->used++];
    e->vaddr = qemu_plugin_tb_vaddr(tb);
    qemu_plugin_register_vcpu_tb_exec_inline(tb, QEMU_PLUGIN_INLINE_ADD_U64, &e->insns, n);
}

static void at_exit(qemu_plugin_id_t id, void *p) {
    (void)id; (void)p;
    FILE *f = fopen(out, "w");
    if (f) { fprintf(f, "%llu\n", (unsigned long long)insns); fclose(f); }
    if (!tbs[0] || !(f = fopen(tbs, "w"))) return;
    for (struct chunk *c = chunks; c; c = c->next)
        for (size_t i = 0; i < c->used; i++)
            if (c->e[i].insns)
                fprintf(f, "%llx %llu\n", (unsigned long long)c->e[i].vaddr,
                        (unsigned long long)c->e[i].insns);
    fclose(f);
}

__attribute__((visibility("default")))
int qemu_plugin_install(qemu_plugin_id_t id, const void *info, int argc, char **argv) {
    (void)info;
    for (int i = 0; i < argc; i++)
        if (!strncmp(argv[i], "out=", 4)) snprintf(out, sizeof out, "%s", argv[i] + 4);
        else if (!strncmp(argv[i], "tbs=", 4)) snprintf(tbs, sizeof tbs, "%s", argv[i] + 4);
    if (!out[0]) return -1;
    qemu_plugin_register_vcpu_tb_trans_cb(id, tb_trans);
    qemu_plugin_register_atexit_cb(id, at_exit, NULL);
    return 0;
}
EOF
  cc -O2 -shared -fPIC -o "$plugin.tmp" "$src"
  rm -f "$src"
  mv "$plugin.tmp" "$plugin"
fi
count="$(mktemp)"
trap 'rm -f "$count"' EXIT
status=0
popt="$plugin,out=$count"
dopt=()
if [ -n "${QEMU_INSNS_TBS:-}" ]; then
  popt="$popt,tbs=$QEMU_INSNS_TBS"
  dopt=(-d page -D "$QEMU_INSNS_TBS.page")
fi
"$qemu" -cpu "${QEMU_CPU:-max}" -L "${QEMU_SYSROOT:-/usr/aarch64-linux-gnu}" \
  -plugin "$popt" "${dopt[@]}" "$@" >&2 || status=$?
if [ -s "$count" ]; then
  cat "$count"
else
  echo "$0: no count written (plugin not loaded?)" >&2
  [ "$status" -ne 0 ] || status=1
fi
exit "$status"
