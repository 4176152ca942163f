#!/usr/bin/env python3
"""Import cycles between the files of a Rust crate.

    python3 scripts/module_cycles.py daemon control      # crate directories (default: all)

Builds the graph "file A names an item of file B" from every `crate::`, `super::` and `self::`
path in the crate's code (`use` trees expanded, paths in expressions too; comments and string
literals skipped, by scripts/rust_source.py; `mod` declarations are not imports), each path
resolved to the file of the longest module prefix it names. Inline modules (`mod tests { ... }`) belong to their file, so a
test module's `use super::*` is no edge. Prints every strongly connected component of more than
one file (an import cycle) and exits with status 1 if there is one.
"""

import os
import re
import sys

from rust_source import strip_code

IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
PATH_RE = re.compile(r"\b(crate|super|self)((?:::" + IDENT + r")+|::\*|::\{)")


def module_files(src):
    """Module path (tuple) -> file, for every .rs file under src."""
    mods = {}
    for dirpath, _, files in os.walk(src):
        for f in files:
            if not f.endswith(".rs"):
                continue
            full = os.path.join(dirpath, f)
            rel = os.path.relpath(full, src)[: -len(".rs")].split(os.sep)
            if rel in (["lib"], ["main"]):
                path = ()
            elif rel[-1] == "mod":
                path = tuple(rel[:-1])
            else:
                path = tuple(rel)
            # main.rs and lib.rs are separate crates when both exist; the library wins.
            if path == () and () in mods and rel == ["main"]:
                continue
            mods[path] = full
    return mods


def expand_use_tree(tree):
    """`a::{b, c::{d, e}}` -> ["a::b", "a::c::d", "a::c::e"] (aliases and globs dropped)."""
    tree = re.sub(r"\s+", "", tree)
    if "{" not in tree:
        return [re.sub(r"as" + IDENT + "$", "", tree.split(" as ")[0])]
    i = tree.index("{")
    prefix, inner = tree[:i], tree[i + 1 : tree.rindex("}")]
    parts, depth, cur = [], 0, ""
    for ch in inner:
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
            continue
        depth += ch == "{"
        depth -= ch == "}"
        cur += ch
    if cur:
        parts.append(cur)
    out = []
    for p in parts:
        for e in expand_use_tree(p):
            out.append(prefix + e if e != "self" else prefix.rstrip(":"))
    return out


BARE_RE = re.compile(r"(?<![:A-Za-z0-9_])(" + IDENT + r")((?:::" + IDENT + r")+)")


def paths_in(code):
    """(position, path) for every crate/super/self path in `code` and every bare path (`api::x`,
    a child module named without `self::`; the caller keeps those whose head is one), `use`
    trees expanded."""
    found = []
    for m in re.finditer(r"\buse\s+([^;]+);", code):
        for p in expand_use_tree(m.group(1)):
            found.append((m.start(), p))
    spans = [(m.start(), m.end()) for m in re.finditer(r"\buse\s+[^;]+;", code)]
    for m in PATH_RE.finditer(code):
        if any(a <= m.start() < b for a, b in spans):
            continue
        found.append((m.start(), m.group(0).rstrip(":{").rstrip(":*")))
    for m in BARE_RE.finditer(code):
        if m.group(1) in ("crate", "super", "self") or any(a <= m.start() < b for a, b in spans):
            continue
        found.append((m.start(), m.group(0)))
    return found


def inline_module_at(code):
    """A function pos -> tuple of inline module names enclosing pos."""
    events = []  # (pos, name or None for a closing brace of an inline module)
    stack = []
    depth = 0
    marks = []
    i = 0
    for m in re.finditer(r"\bmod\s+(" + IDENT + r")\s*\{|[{}]", code):
        tok = m.group(0)
        if tok.startswith("mod"):
            depth += 1
            stack.append((m.group(1), depth))
            marks.append((m.end(), tuple(n for n, _ in stack)))
        elif tok == "{":
            depth += 1
        else:
            if stack and stack[-1][1] == depth:
                stack.pop()
                marks.append((m.end(), tuple(n for n, _ in stack)))
            depth -= 1
    marks.sort()

    def at(pos):
        cur = ()
        for p, mods in marks:
            if p > pos:
                break
            cur = mods
        return cur

    return at


def resolve(path, here, mods):
    """The module-path tuple `path` (as written in module `here`) names, as the longest module
    prefix that exists."""
    segs = path.split("::")
    if segs[0] not in ("crate", "super", "self"):
        # A bare path names a child module of `here` (uniform paths), or something external.
        if tuple(here) + (segs[0],) not in mods:
            return None
        segs = ["self"] + segs
    if segs[0] == "crate":
        base, rest = [], segs[1:]
    else:
        base = list(here)
        rest = segs
        while rest and rest[0] in ("super", "self"):
            if rest[0] == "super":
                if not base:
                    return None
                base.pop()
            rest = rest[1:]
    full = base + rest
    for k in range(len(full), -1, -1):
        if tuple(full[:k]) in mods:
            return tuple(full[:k])
    return None


def crate_graph(crate_dir):
    src = os.path.join(crate_dir, "src")
    mods = module_files(src)
    file_of = mods
    graph = {f: set() for f in mods.values()}
    for mpath, f in mods.items():
        code = strip_code(open(f, encoding="utf-8").read())
        at = inline_module_at(code)
        for pos, p in paths_in(code):
            here = mpath + at(pos)
            target = resolve(p, here, mods)
            if target is None:
                continue
            tf = file_of[target]
            if tf != f:
                graph[f].add(tf)
    return graph


def cycles(graph):
    """Strongly connected components of more than one node (Tarjan)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def main(argv):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    crates = argv or sorted(
        d for d in os.listdir(root) if os.path.isfile(os.path.join(root, d, "Cargo.toml"))
        and os.path.isdir(os.path.join(root, d, "src"))
    )
    bad = False
    for c in crates:
        d = c if os.path.isabs(c) else os.path.join(root, c)
        g = crate_graph(d)
        found = cycles(g)
        edges = sum(len(v) for v in g.values())
        if not found:
            print(f"{c}: {len(g)} files, {edges} imports between them, no cycle")
            continue
        bad = True
        print(f"{c}: {len(found)} import cycle(s):")
        for comp in found:
            rel = [os.path.relpath(f, d) for f in comp]
            print("  " + " <-> ".join(rel))
            for f in comp:
                for t in sorted(g[f] & set(comp)):
                    print(f"    {os.path.relpath(f, d)} -> {os.path.relpath(t, d)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
