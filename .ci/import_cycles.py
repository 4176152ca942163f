#!/usr/bin/env python3
"""Import cycles between the modules of a Rust crate, level by level.

    python3 .ci/import_cycles.py sim-backend/src protocols/src ...

For every module, each path it names (`use` trees and inline `crate::`/`super::`/`self::`/child
paths, comments and strings stripped) is resolved to the deepest module it reaches. A reference
from module S to module T is an edge between the two children of their lowest common ancestor
that contain S and T: siblings importing each other, at any depth, form a cycle. References
between a module and its own ancestors are not edges — a parent holds the struct its child
modules extend (`layer/mod.rs` and `layer/predict.rs`), and the child is part of the parent.
Method calls on a shared struct are not imports and are not seen.

Prints every cycle found (as the files involved) and exits 1 if there is one; with `-v` also
prints the sibling edges.
"""

import os
import re
import sys

# The source reader shared with scripts/module_cycles.py.
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))
from rust_source import strip_code  # noqa: E402


class Module:
    def __init__(self, path, file, parent):
        self.path = path  # tuple of names from the crate root
        self.file = file  # the file holding the module's body (inline modules: the enclosing file)
        self.parent = parent
        self.children = {}
        self.body = ""


def module_tree(src_dir):
    """Modules of the crate rooted at src_dir/lib.rs (or main.rs), inline ones included."""
    root_file = next(
        os.path.join(src_dir, f) for f in ("lib.rs", "main.rs") if os.path.exists(os.path.join(src_dir, f))
    )
    root = Module((), root_file, None)
    modules = [root]

    def load(mod, text, dir_for_children):
        # Inline modules `mod x { ... }` are carved out of the text; `mod x;` loads a file.
        body, i = [], 0
        pat = re.compile(r"(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*(;|\{)")
        while True:
            m = pat.search(text, i)
            if not m:
                body.append(text[i:])
                break
            body.append(text[i:m.start()])
            name = m.group(1)
            child_path = mod.path + (name,)
            if m.group(2) == ";":
                cands = [os.path.join(dir_for_children, name + ".rs"), os.path.join(dir_for_children, name, "mod.rs")]
                f = next((c for c in cands if os.path.exists(c)), None)
                i = m.end()
                if f is None:
                    continue
                child = Module(child_path, f, mod)
                mod.children[name] = child
                modules.append(child)
                sub_dir = os.path.join(dir_for_children, name)
                load(child, strip_code(open(f, encoding="utf-8").read()), sub_dir)
            else:
                depth, j = 1, m.end()
                while j < len(text) and depth:
                    depth += {"{": 1, "}": -1}.get(text[j], 0)
                    j += 1
                child = Module(child_path, mod.file, mod)
                mod.children[name] = child
                modules.append(child)
                load(child, text[m.end():j - 1], os.path.join(dir_for_children, name))
                i = j
        mod.body = "".join(body)

    root_dir = os.path.dirname(root_file)
    load(root, strip_code(open(root_file, encoding="utf-8").read()), root_dir)
    return root, modules


def use_paths(body):
    """Every path a module's `use` declarations import, as lists of segments."""
    paths = []
    for m in re.finditer(r"\buse\s+([^;]+);", body):
        paths.extend(expand(re.sub(r"\s+", "", m.group(1))))
    return paths


def expand(tree):
    """`a::{b::c,d}` -> [[a,b,c],[a,d]]."""
    if "{" not in tree:
        return [[s for s in re.sub(r"\bas\w+$", "", tree).split("::") if s]]
    k = tree.index("{")
    prefix = [s for s in tree[:k].split("::") if s]
    inner = tree[k + 1:tree.rindex("}")]
    parts, depth, cur = [], 0, ""
    for ch in inner:
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
            continue
        depth += {"{": 1, "}": -1}.get(ch, 0)
        cur += ch
    if cur:
        parts.append(cur)
    out = []
    for p in parts:
        if p == "self":
            out.append(prefix)
        else:
            out.extend(prefix + q for q in expand(p))
    return out


def resolve(mod, segs, root):
    """The deepest module a path from `mod` reaches (None: outside the crate)."""
    if not segs:
        return None
    head, rest = segs[0], segs[1:]
    if head == "crate":
        cur = root
    elif head == "super":
        cur = mod.parent
        while rest and rest[0] == "super":
            cur, rest = cur.parent, rest[1:]
    elif head == "self":
        cur = mod
    elif head in mod.children:
        cur, rest = mod.children[head], rest
    else:
        return None
    for s in rest:
        if s in cur.children:
            cur = cur.children[s]
        else:
            break
    return cur


def ancestors(m):
    out = []
    while m is not None:
        out.append(m)
        m = m.parent
    return out


def crate_edges(src_dir):
    root, modules = module_tree(src_dir)
    edges = {}  # (parent path) -> {(child a, child b)}
    for mod in modules:
        paths = use_paths(mod.body)
        for m in re.finditer(r"\b((?:crate|super|self)(?:::\w+)+)", mod.body):
            paths.append(m.group(1).split("::"))
        for m in re.finditer(r"(?<![\w:])(\w+)((?:::\w+)+)", mod.body):
            if m.group(1) in mod.children:
                paths.append([m.group(1)] + m.group(2).split("::")[1:])
        for p in paths:
            t = resolve(mod, p, root)
            if t is None or t is mod:
                continue
            sa, ta = ancestors(mod), ancestors(t)
            if t in sa or mod in ta:
                continue  # a module and its own ancestor: part of one another
            lca = next(a for a in sa if a in ta)
            cs = sa[sa.index(lca) - 1]
            ct = ta[ta.index(lca) - 1]
            edges.setdefault(lca, set()).add((cs, ct))
    return edges


def cycles(nodes, succ):
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in succ.get(v, ()):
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
                out.append(comp)

    for v in nodes:
        if v not in index:
            visit(v)
    return out


def main(argv):
    verbose = "-v" in argv
    dirs = [a for a in argv if a != "-v"]
    found = False
    for d in dirs:
        edges = crate_edges(d)
        n_edges = 0
        for parent, es in edges.items():
            succ = {}
            for a, b in es:
                succ.setdefault(a, set()).add(b)
                n_edges += 1
                if verbose:
                    print(f"{d}: {os.path.relpath(a.file, d)}::{'::'.join(a.path)} -> {'::'.join(b.path)}")
            for comp in cycles(list(succ), succ):
                found = True
                names = ", ".join(sorted("::".join(m.path) + f" ({os.path.relpath(m.file, d)})" for m in comp))
                print(f"{d}: import cycle between {names}")
        print(f"{d}: {n_edges} sibling import edges checked")
    if not found:
        print("no import cycles")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
