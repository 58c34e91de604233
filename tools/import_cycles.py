#!/usr/bin/env python3
"""Fails when modules of a crate import each other in a circle.

At every level of the module tree: an edge `a -> b` between sibling modules
`p::a` and `p::b` is a path (`crate::p::b::..`, `super::b::..`, in a `use`
or inline) in a file of `p::a` or its descendants, outside `#[cfg(test)]`
modules (tests may reach anywhere) and comments. Circles are reported as
strongly connected components, one file:line per edge.

Usage: tools/import_cycles.py CRATE_DIR...   (exit 1 on any cycle)
"""
import re
import sys
from pathlib import Path

PATH_RE = re.compile(r"\b((?:crate|super|self)(?:::\w+)+)")
BRACE_RE = re.compile(r"\b((?:crate|super|self)(?:::\w+)*)::\{([^}]*)\}", re.S)


def strip_tests(text: str) -> str:
    """Blanks every `#[cfg(test)] mod x { ... }` block (brace matched),
    keeping line numbers."""
    out, i = [], 0
    for m in re.finditer(r"#\[cfg\(test\)\]\s*(pub(\(crate\))?\s+)?mod\s+\w+\s*\{", text):
        if m.start() < i:
            continue
        out.append(text[i:m.start()])
        depth, j = 1, m.end()
        while j < len(text) and depth:
            depth += {"{": 1, "}": -1}.get(text[j], 0)
            j += 1
        out.append("\n" * text[m.start():j].count("\n"))
        i = j
    out.append(text[i:])
    return "".join(out)


def strip_comments(text: str) -> str:
    return re.sub(r"//[^\n]*", "", text)


def module_of(src: Path, f: Path):
    """The module path of a file: src/a/b.rs and src/a/b/mod.rs are [a, b]."""
    parts = list(f.relative_to(src).with_suffix("").parts)
    if parts[-1] == "mod" or (len(parts) == 1 and parts[0] in ("lib", "main")):
        parts = parts[:-1]
    return parts


def resolve(path: str, here):
    """An absolute module path for `crate::..`, `super::..`, `self::..`."""
    words = path.split("::")
    if words[0] == "crate":
        return words[1:]
    base = list(here)
    while words and words[0] in ("super", "self"):
        if words.pop(0) == "super":
            base = base[:-1]
    return base + words


def edges(crate: Path):
    """Edges between sibling modules: `(parent, a, b) -> file:line` when code
    in module `parent::a` names something in `parent::b`."""
    src = crate / "src"
    files = sorted(src.rglob("*.rs"))
    modules = {tuple(module_of(src, f)) for f in files}
    modules |= {m[:k] for m in modules for k in range(len(m))}
    found = {}
    for f in files:
        here = module_of(src, f)
        text = strip_comments(strip_tests(f.read_text()))
        refs = [(m.group(1), m.start()) for m in PATH_RE.finditer(text)]
        for m in BRACE_RE.finditer(text):
            for part in m.group(2).split(","):
                word = part.strip()
                if word and word != "self":
                    refs.append((m.group(1) + "::" + word, m.start()))
        for path, pos in refs:
            target = resolve(path, here)
            k = 0
            while k < min(len(here), len(target)) and here[k] == target[k]:
                k += 1
            if k >= len(here) or k >= len(target):
                continue  # a module naming its own descendants or ancestors
            parent, a, b = tuple(here[:k]), here[k], target[k]
            if parent + (b,) not in modules:
                continue  # an item of the parent, not a sibling module
            line = text.count("\n", 0, pos) + 1
            found.setdefault((parent, a, b), f"{f}:{line}")
    return found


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
        found = edges(crate)
        for parent in sorted({p for p, _, _ in found}):
            adj, nodes = {}, set()
            for (p, a, b) in found:
                if p == parent:
                    adj.setdefault(a, []).append(b)
                    nodes |= {a, b}
            for comp in sccs(nodes, adj):
                if len(comp) < 2:
                    continue
                bad = True
                where = "::".join(("crate",) + parent)
                print(f"{crate}: import circle between modules of {where}: {', '.join(comp)}:")
                for (p, a, b), at in sorted(found.items()):
                    if p == parent and a in comp and b in comp:
                        print(f"  {a} -> {b}  ({at})")
    if not bad:
        print("no import circles in", ", ".join(argv))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
