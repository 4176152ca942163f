"""Rust source as the import checks read it: code only, comments and literals blanked.

    from rust_source import strip_code

Used by scripts/module_cycles.py (file-level cycles) and .ci/import_cycles.py (sibling-module
cycles), so that both see the same code.
"""

import re

# A char literal: one char, an escape (`'\n'`, `'\''`), a unicode or a byte escape. A lifetime
# (`'a`) has no closing quote and is left alone.
CHAR_RE = re.compile(r"'(?:\\u\{[0-9a-fA-F]+\}|\\x[0-9a-fA-F]{2}|\\.|[^\\'])'")
RAW_RE = re.compile(r'r(#*)"')


def _blank(seg):
    """`seg` as spaces, its newlines kept (so positions and lines stay where they were)."""
    return "".join("\n" if ch == "\n" else " " for ch in seg)


def _ident_char(ch):
    return ch.isalnum() or ch == "_"


def _raw_string_at(text, i):
    """The match of a raw string's opening (`r"`, `r#"`, also in `br"`) at `i`, or None."""
    if text[i] != "r":
        return None
    m = RAW_RE.match(text, i)
    if not m:
        return None
    before = text[i - 1] if i > 0 else ""
    if before == "b":
        before = text[i - 2] if i > 1 else ""
    if before and _ident_char(before):
        return None
    return m


def strip_code(text):
    """The text with comments (nested block comments too) and string/char literals blanked:
    same length, same line structure, no brace or path from a doc or a literal left."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append(_blank(text[i:j]))
            i = j
        elif text.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append(_blank(text[i:j]))
            i = j
        elif (m := _raw_string_at(text, i)) is not None:
            end = '"' + m.group(1)
            j = text.find(end, m.end())
            j = n if j < 0 else j + len(end)
            out.append(_blank(text[i:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            j = min(j + 1, n)
            out.append(_blank(text[i:j]))
            i = j
        elif c == "'" and (m := CHAR_RE.match(text, i)) is not None:
            out.append(_blank(m.group(0)))
            i = m.end()
        else:
            out.append(c)
            i += 1
    return "".join(out)
