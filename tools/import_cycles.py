#!/usr/bin/env python3
"""Fails when modules of a crate import each other in a circle.

An edge `a -> b` is a `crate::b` path (in a `use` or inline) in the files of
top-level module `a` of a crate's `src/`, outside `#[cfg(test)]` modules
(tests may reach anywhere). Cycles are reported as strongly connected
components, with one file:line per edge so the import is easy to find.

Usage: tools/import_cycles.py CRATE_DIR...   (exit 1 on any cycle)
"""
import re
import sys
from pathlib import Path

PATH_RE = re.compile(r"\bcrate::(\w+)")
BRACE_RE = re.compile(r"\bcrate::\{([^}]*)\}", re.S)


def strip_tests(text: str) -> str:
    """Drops every `#[cfg(test)] mod x { ... }` block (brace matched)."""
    out, i = [], 0
    for m in re.finditer(r"#\[cfg\(test\)\]\s*(pub(\(crate\))?\s+)?mod\s+\w+\s*\{", text):
        if m.start() < i:
            continue
        out.append(text[i:m.start()])
        depth, j = 1, m.end()
        while j < len(text) and depth:
            depth += {"{": 1, "}": -1}.get(text[j], 0)
            j += 1
        out.append("\n" * text[m.start():j].count("\n"))  # keep line numbers
        i = j
    out.append(text[i:])
    return "".join(out)


def strip_comments(text: str) -> str:
    return re.sub(r"//[^\n]*", "", text)


def top_module(src: Path, f: Path) -> str:
    rel = f.relative_to(src).parts
    name = rel[0]
    return name[:-3] if name.endswith(".rs") else name


def edges(crate: Path):
    src = crate / "src"
    mods = {top_module(src, f) for f in src.rglob("*.rs")} - {"lib", "main"}
    found = {}
    for f in sorted(src.rglob("*.rs")):
        a = top_module(src, f)
        if a in ("lib", "main"):
            continue
        text = strip_comments(strip_tests(f.read_text()))
        targets = []
        for m in PATH_RE.finditer(text):
            targets.append((m.group(1), m.start()))
        for m in BRACE_RE.finditer(text):
            for part in m.group(1).split(","):
                word = part.strip().split("::")[0].strip()
                if word:
                    targets.append((word, m.start()))
        for b, pos in targets:
            if b in mods and b != a:
                line = text.count("\n", 0, pos) + 1
                found.setdefault((a, b), f"{f}:{line}")
    return mods, found


def sccs(nodes, adj):
    """Tarjan's strongly connected components."""
    index, low, stack, on, out, n = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in adj.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(sorted(comp))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return out


def main(argv):
    bad = False
    for crate in map(Path, argv):
        mods, found = edges(crate)
        adj = {}
        for a, b in found:
            adj.setdefault(a, []).append(b)
        for comp in sccs(mods, adj):
            if len(comp) < 2:
                continue
            bad = True
            print(f"{crate}: import circle between modules {', '.join(comp)}:")
            for (a, b), where in sorted(found.items()):
                if a in comp and b in comp:
                    print(f"  {a} -> {b}  ({where})")
    if not bad:
        print("no import circles in", ", ".join(argv))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
