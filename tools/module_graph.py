#!/usr/bin/env python3
"""Which files of a Rust crate import which: lists each source file's crate-internal imports and
fails if two files import each other, directly or through others.

An import is a `crate::`, `super::` or (from the crate root) child-module path in code, with use
trees (`crate::a::{b, c::d}`) expanded; comments are skipped, test modules count (`super::` in a
file's inline modules, such as its `mod tests`, means the file itself). A `mod` declaration is not an import, so a parent
file that only declares its child and a child that uses its parent's items form no circle.

Usage: tools/module_graph.py CRATE_SRC_DIR (e.g. runtime/engine/src); exit status 1 on a circle.
"""

import os
import re
import sys


def modules(src):
    """Module path ('crate', 'crate::conv', 'crate::conv::raster') -> file, for every .rs file."""
    found = {}
    for folder, _, files in os.walk(src):
        for name in files:
            if not name.endswith(".rs"):
                continue
            rel = os.path.relpath(os.path.join(folder, name), src)[:-3].split(os.sep)
            if rel[-1] == "mod":
                rel = rel[:-1]
            if rel in (["lib"], ["main"]):
                rel = []
            found["::".join(["crate"] + rel)] = os.path.join(folder, name)
    return found


def code(path):
    """The file's text without comment lines and trailing comments."""
    lines = []
    for line in open(path, encoding="utf-8"):
        if not line.strip().startswith("//"):
            lines.append(re.sub(r"\s//.*$", "", line))
    return "".join(lines)


def use_tree(prefix, text, i):
    """The paths of the use tree at text[i] (just after `prefix::`), as lists of segments."""
    if text[i] != "{":
        m = re.match(r"(\w+(?:::\w+)*|\*)(::\{)?", text[i:])
        path = prefix + [s for s in m.group(1).split("::") if s != "*"]
        return use_tree(path, text, i + len(m.group(0)) - 1) if m.group(2) else [path]
    depth, j, start, items = 0, i, i + 1, []
    while True:
        c = text[j]
        if c == "{":
            depth += 1
        elif c == "}":
            depth -= 1
            if depth == 0:
                items.append((start, j))
                break
        elif c == "," and depth == 1:
            items.append((start, j))
            start = j + 1
        j += 1
    paths = []
    for a, b in items:
        lead = len(text[a:b]) - len(text[a:b].lstrip())
        if text[a:b].strip():
            paths += use_tree(prefix, text[: b], a + lead)
    return paths


def inline_modules(text):
    """(start, end) of every inline `mod name { ... }` block: there `super::` is the file itself."""
    spans = []
    for m in re.finditer(r"\bmod\s+\w+\s*\{", text):
        depth, j = 0, m.end() - 1
        while j < len(text):
            depth += {"{": 1, "}": -1}.get(text[j], 0)
            if depth == 0:
                break
            j += 1
        spans.append((m.start(), j))
    return spans


def imports(name, path, mods):
    """The modules (files) that the file of module `name` imports from, itself excluded."""
    text = code(path)
    here = name.split("::")
    spans = inline_modules(text)
    found = set()
    pattern = r"(?<![\w$])(crate|super|use\s+(?!crate\b|super\b|self\b|std\b)\w+)::"
    for m in re.finditer(pattern, text):
        word = m.group(1)
        if word == "crate":
            base = ["crate"]
        elif word == "super":
            inside = any(a < m.start() < b for a, b in spans)
            base = here if inside else here[:-1]
        else:
            base = here + [word.split()[-1]]
            if "::".join(base) not in mods:
                continue
        for p in use_tree(base, text, m.end()):
            owner = max(
                (k for k in mods if p[: len(k.split("::"))] == k.split("::")),
                key=lambda k: len(k.split("::")),
            )
            if owner != name:
                found.add(owner)
    return sorted(found)


def circles(edges):
    """Groups of two or more modules that import each other (strongly connected components)."""
    index, low, on_stack, stack, groups = {}, {}, set(), [], []

    def visit(n):
        index[n] = low[n] = len(index)
        stack.append(n)
        on_stack.add(n)
        for t in edges[n]:
            if t not in index:
                visit(t)
                low[n] = min(low[n], low[t])
            elif t in on_stack:
                low[n] = min(low[n], index[t])
        if low[n] == index[n]:
            group = []
            while True:
                x = stack.pop()
                on_stack.discard(x)
                group.append(x)
                if x == n:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for n in sorted(edges):
        if n not in index:
            visit(n)
    return groups


def main():
    src = sys.argv[1]
    mods = modules(src)
    edges = {n: imports(n, p, mods) for n, p in mods.items()}
    short = lambda n: n.replace("crate::", "")
    for n in sorted(edges, key=lambda n: mods[n]):
        targets = ", ".join(map(short, edges[n])) or "(none)"
        print(f"{os.path.relpath(mods[n], src):<18} -> {targets}")
    groups = circles(edges)
    for g in groups:
        print("circle among:", ", ".join(map(short, g)))
    if groups:
        sys.exit(1)
    print(f"acyclic: {len(edges)} files, {sum(map(len, edges.values()))} import edges")


if __name__ == "__main__":
    main()
