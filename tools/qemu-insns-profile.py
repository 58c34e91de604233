#!/usr/bin/env python3
"""Guest instructions per function of a tools/qemu-insns.sh run.

    QEMU_INSNS_TBS=/tmp/a.tbs tools/qemu-insns.sh BINARY ARGS...
    tools/qemu-insns-profile.py BINARY /tmp/a.tbs [--minus /tmp/b.tbs] [--top N]

Adds the per-block counts (`VADDR INSNS` lines) up per symbol of BINARY (from
`nm -C -S -n`, $NM overrides; the load address is `start_code` of qemu's
`-d page` log, FILE.page). With --minus, the second run's counts are
subtracted per function (e.g. the same command with one step more minus one
step less: the instructions of one step). Blocks outside BINARY (ld.so, libc)
count as "[outside the binary]". Prints the top N functions with their share.
"""
import argparse
import collections
import bisect
import os
import re
import subprocess


def load_base(page_log):
    with open(page_log) as f:
        for line in f:
            if line.startswith("start_code"):
                return int(line.split()[1], 16)
    raise SystemExit(f"{page_log}: no start_code line (qemu -d page)")


def symbols(binary):
    nm = os.environ.get("NM", "nm")
    out = subprocess.run([nm, "-C", "-S", "-n", "--defined-only", binary],
                         check=True, capture_output=True, text=True).stdout
    syms = []
    for line in out.splitlines():
        parts = line.split(" ", 3)
        if len(parts) == 4 and parts[2] in "tTwW":
            syms.append((int(parts[0], 16), int(parts[1], 16), parts[3]))
    return syms


def short(name):
    # Drop the legacy-mangling hash, the crate prefix and generic arguments
    # nested below the first level (`<I8Dot as DotPolicy>::dense` stays).
    name = re.sub(r"::h[0-9a-f]{16}$", "", name).replace("fourd_core::", "")
    depth, outn = 0, []
    for ch in name:
        if ch == "<":
            depth += 1
            if depth == 2:
                outn.append("<..>")
        elif ch == ">":
            depth -= 1
        if depth <= 1 and ch not in "<>" or depth == 1 and ch == "<" or depth == 0 and ch == ">":
            outn.append(ch)
    return re.sub(r"\w+::", lambda m: "" if m.group(0) in ("kernels::", "dot::") else m.group(0),
                  "".join(outn))[:110]


def per_function(tbs, base, syms):
    starts = [s[0] for s in syms]
    counts = collections.Counter()
    with open(tbs) as f:
        for line in f:
            a, n = line.split()
            off = int(a, 16) - base
            i = bisect.bisect_right(starts, off) - 1
            if i >= 0 and off < syms[i][0] + max(syms[i][1], 1):
                counts[short(syms[i][2])] += int(n)
            else:
                counts["[outside the binary]"] += int(n)
    return counts


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("binary")
    ap.add_argument("tbs")
    ap.add_argument("--minus")
    ap.add_argument("--top", type=int, default=25)
    a = ap.parse_args()
    syms = symbols(a.binary)
    c = per_function(a.tbs, load_base(a.tbs + ".page"), syms)
    if a.minus:
        c.subtract(per_function(a.minus, load_base(a.minus + ".page"), syms))
    total = sum(c.values())
    print(f"{total} guest instructions")
    for name, n in sorted(c.items(), key=lambda kv: -kv[1])[: a.top]:
        print(f"{n:>13} {100.0 * n / total:5.1f}%  {name}")


if __name__ == "__main__":
    main()
