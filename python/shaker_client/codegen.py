"""Generates ``shaker_client/messages.py`` from the API's JSON Schema.

    cargo run --bin shaker -- api schema > docs/api-schema.json
    python3 -m shaker_client.codegen ../docs/api-schema.json -o shaker_client/messages.py   # in python/

Each object type of the schema's ``$defs`` becomes a dataclass, each string enum an ``Enum``,
each tagged union (``Request``, ``Event``, ``InjectedFault``) a base class with one subclass per
variant (``StatusRequest``, ``RunEndedEvent``, ...). The schema itself is embedded, and every
``from_json`` validates against it (``_runtime``). tests/test_codegen.py fails when messages.py
is not what this gives for docs/api-schema.json.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import keyword
import sys
import textwrap
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

#: Definitions that get no class: `RequestLine` is `Request` with the line's `id` and `token`,
#: which the client adds itself.
SKIP = {"RequestLine"}

#: Suffixes of the variant classes of each tagged union.
SUFFIX = {"Request": "Request", "Event": "Event", "InjectedFault": "Fault"}


def camel(s: str) -> str:
    return "".join(p[:1].upper() + p[1:] for p in s.replace("-", "_").split("_") if p)


def ident(s: str) -> str:
    return s + "_" if keyword.iskeyword(s) else s


def string_enum(schema: Any) -> Optional[List[Tuple[str, str]]]:
    """(value, description) of a string enum's members, or None if it is not one."""
    if not isinstance(schema, dict):
        return None
    if schema.get("type") == "string" and "enum" in schema:
        return [(v, "") for v in schema["enum"]]
    alts = schema.get("oneOf")
    if alts and all(
        isinstance(a, dict) and a.get("type") == "string" and ("const" in a or "enum" in a)
        for a in alts
    ):
        out = []
        for a in alts:
            values = [a["const"]] if "const" in a else a["enum"]
            out += [(v, a.get("description", "")) for v in values]
        return out
    return None


def tag_of(schema: Any) -> Optional[str]:
    """The tag property of a tagged union (a property every alternative requires as a const)."""
    alts = schema.get("oneOf") if isinstance(schema, dict) else None
    if not alts or not all(isinstance(a, dict) and a.get("type") == "object" for a in alts):
        return None
    common = None
    for a in alts:
        consts = {
            k for k, v in a.get("properties", {}).items()
            if isinstance(v, dict) and "const" in v and k in a.get("required", [])
        }
        common = consts if common is None else common & consts
    return sorted(common)[0] if common else None


class Gen:
    def __init__(self, schema: Dict[str, Any]):
        self.schema = schema
        self.defs: Dict[str, Any] = schema["$defs"]
        self.kind: Dict[str, str] = {}
        for name, d in self.defs.items():
            if string_enum(d) is not None:
                self.kind[name] = "enum"
            elif tag_of(d) is not None:
                self.kind[name] = "union"
            elif isinstance(d, dict) and d.get("type") == "object" and "properties" in d:
                self.kind[name] = "class"
            else:
                self.kind[name] = "any"

    def pytype(self, s: Any) -> str:
        if s is True or s == {} or not isinstance(s, dict):
            return "Any"
        if "$ref" in s:
            name = s["$ref"].rsplit("/", 1)[-1]
            return "Any" if self.kind.get(name) == "any" else f'"{name}"'
        for k in ("anyOf", "oneOf"):
            if k in s:
                parts = [self.pytype(a) for a in s[k] if a != {"type": "null"}]
                nullable = any(a == {"type": "null"} for a in s[k])
                inner = parts[0] if len(set(parts)) == 1 else f"Union[{', '.join(parts)}]"
                return f"Optional[{inner}]" if nullable else inner
        t = s.get("type")
        types = t if isinstance(t, list) else [t]
        nullable = "null" in types
        types = [x for x in types if x != "null"]
        base = {
            "integer": "int", "number": "float", "boolean": "bool", "string": "str",
        }.get(types[0] if len(types) == 1 else "", None)
        if base is None and types == ["array"]:
            items = s.get("items")
            if items is None and "prefixItems" in s:
                kinds = {self.pytype(p) for p in s["prefixItems"]}
                items_t = kinds.pop() if len(kinds) == 1 else "Any"
            else:
                items_t = self.pytype(items) if items is not None else "Any"
            base = f"List[{items_t}]"
        if base is None and types == ["object"]:
            base = "Dict[str, Any]"
        if base is None:
            base = "Any"
        return f"Optional[{base}]" if nullable and base != "Any" else base

    def fields(self, obj: Dict[str, Any], skip: Tuple[str, ...] = ()) -> List[str]:
        required = set(obj.get("required", []))
        out = []
        for key, prop in obj.get("properties", {}).items():
            if key in skip:
                continue
            desc = prop.get("description", "") if isinstance(prop, dict) else ""
            for line in textwrap.wrap(desc, 92):
                out.append(f"    #: {line}")
            t = self.pytype(prop)
            name = ident(key)
            meta = f", metadata={{'json': {key!r}}}" if name != key else ""
            if key in required:
                out.append(f"    {name}: {t}" + (f" = field({meta[2:]})" if meta else ""))
            else:
                if not t.startswith("Optional[") and t != "Any":
                    t = f"Optional[{t}]"
                out.append(f"    {name}: {t} = field(default=None{meta})")
        return out

    @staticmethod
    def doc(text: str, indent: str = "    ") -> List[str]:
        text = (text or "").replace('"""', "'''").strip()
        if not text:
            return []
        lines = textwrap.wrap(text, 96 - len(indent))
        if len(lines) == 1:
            return [f'{indent}"""{lines[0]}"""']
        return [f'{indent}"""{lines[0]}'] + [f"{indent}{x}" for x in lines[1:]] + [f'{indent}"""']

    def emit(self, text: str, sha: str) -> str:
        o: List[str] = []
        o += [
            "# Generated by `python -m shaker_client.codegen` from docs/api-schema.json",
            f"# (sha256 {sha}); do not edit: regenerate (docs/api.md, \"Python\").",
            '"""The daemon\'s API messages as classes, generated from its JSON Schema',
            "(``shaker api schema``). ``X.from_json(d)`` validates ``d`` against the schema and",
            "returns an ``X``; ``x.to_json()`` gives the JSON back.",
            '"""',
            "",
            "from __future__ import annotations",
            "",
            "import enum",
            "import json",
            "from dataclasses import dataclass, field",
            "from typing import Any, ClassVar, Dict, List, Optional, Union",
            "",
            "from . import _runtime",
            "",
            f"SCHEMA: Dict[str, Any] = json.loads({text!r})",
            "_API = _runtime.Schema(SCHEMA['$defs'])",
            "",
            "#: The longest request line the daemon reads, bytes.",
            f"MAX_LINE: int = {self.schema.get('x-max-line-bytes', 1 << 20)}",
            "",
        ]
        registered: List[str] = []
        for name, d in self.defs.items():
            kind = self.kind[name]
            if name in SKIP:
                continue
            if kind == "enum":
                o += ["", f"class {name}(str, enum.Enum):"] + self.doc(d.get("description", ""))
                for value, desc in string_enum(d):
                    for line in textwrap.wrap(desc, 92):
                        o.append(f"    #: {line}")
                    o.append(f"    {ident(value.upper().replace('-', '_'))} = {value!r}")
                o.append("")
                registered.append(name)
            elif kind == "class":
                o += ["", "@dataclass(kw_only=True)", f"class {name}(_runtime.Message):"]
                o += self.doc(d.get("description", ""))
                o.append(f"    _SCHEMA_REF: ClassVar[Dict[str, Any]] = {{'$ref': '#/$defs/{name}'}}")
                o += self.fields(d)
                o.append("")
                registered.append(name)
            elif kind == "union":
                o += self.union(name, d)
                registered.append(name)
        o += ["", "for _name in " + repr(registered) + ":", "    _API.classes[_name] = globals()[_name]",
              "_runtime.Message._API = _API", "_runtime.Union._API = _API", ""]
        o += self.methods()
        return "\n".join(o).rstrip() + "\n"

    def union(self, name: str, d: Dict[str, Any]) -> List[str]:
        tag = tag_of(d)
        suffix = SUFFIX.get(name, name)
        o = ["", f"class {name}(_runtime.Union):"] + self.doc(d.get("description", ""))
        o += [f"    _TAG: ClassVar[str] = {tag!r}",
              f"    _SCHEMA_REF: ClassVar[Dict[str, Any]] = {{'$ref': '#/$defs/{name}'}}", ""]
        variants = []
        for i, alt in enumerate(d["oneOf"]):
            value = alt["properties"][tag]["const"]
            cls = camel(value) + suffix
            variants.append((value, cls))
            ref = f"SCHEMA['$defs'][{name!r}]['oneOf'][{i}]"
            o += ["", "@dataclass(kw_only=True)", f"class {cls}(_runtime.Message, {name}):"]
            o += self.doc(alt.get("description", "") or f"`{value}`.")
            if name == "Request":
                params = alt.get("properties", {}).get("params")
                o.append(f"    METHOD: ClassVar[str] = {value!r}")
                if params is None:
                    o.append("    _SCHEMA_REF: ClassVar[Dict[str, Any]] = {'type': 'object'}")
                    o += ["", "    def params_json(self) -> Optional[Dict[str, Any]]:",
                          "        return None"]
                else:
                    o.append(f"    _SCHEMA_REF: ClassVar[Dict[str, Any]] = {ref}['properties']['params']")
                    o += self.fields(params)
                    o += ["", "    def params_json(self) -> Optional[Dict[str, Any]]:",
                          "        return self.to_json()"]
                o.append("")
                continue
            o.append(f"    _SCHEMA_REF: ClassVar[Dict[str, Any]] = {ref}")
            o.append(f"    {ident(tag)}: str = field(default={value!r})")
            o += self.fields(alt, skip=(tag,))
            o.append("")
        o.append(f"{name}._VARIANTS = {{" + ", ".join(f"{v!r}: {c}" for v, c in variants) + "}")
        o.append("")
        return o

    def methods(self) -> List[str]:
        ms = self.schema.get("x-methods", {})
        o = ["", "#: The reply class of each method (its ``success: true`` reply).", "REPLIES: Dict[str, type] = {"]
        for method, spec in ms.items():
            o.append(f"    {method!r}: {spec['reply']['$ref'].rsplit('/', 1)[-1]},")
        o += ["}", "", "#: The role each method needs (``watching`` or ``operating``).", "ROLES: Dict[str, str] = {"]
        for method, spec in ms.items():
            o.append(f"    {method!r}: {spec['role']!r},")
        o += ["}", "", "", "def reply_class(method: str) -> type:",
              '    """The class of a successful reply to ``method``."""',
              "    return REPLIES[method]", ""]
        return o


def generate(schema_text: str) -> str:
    schema = json.loads(schema_text)
    compact = json.dumps(schema, separators=(",", ":"), sort_keys=True, ensure_ascii=False)
    sha = hashlib.sha256(schema_text.encode()).hexdigest()
    return Gen(schema).emit(compact, sha)


def main(argv: Optional[List[str]] = None) -> int:
    here = Path(__file__).resolve().parent
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("schema", nargs="?", default=str(here.parent.parent / "docs" / "api-schema.json"))
    ap.add_argument("-o", "--out", default=str(here / "messages.py"))
    a = ap.parse_args(argv)
    text = Path(a.schema).read_text()
    Path(a.out).write_text(generate(text))
    print(f"wrote {a.out} from {a.schema}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
