"""What the generated message classes (``messages``) stand on: a validator for the part of
JSON Schema 2020-12 that docs/api-schema.json uses, and the conversion of validated JSON into
the classes. Standard library only."""

from __future__ import annotations

import dataclasses
import enum
from typing import Any, ClassVar, Dict, Optional

from .errors import SchemaError

_TYPES = {
    "null": lambda v: v is None,
    "boolean": lambda v: isinstance(v, bool),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "string": lambda v: isinstance(v, str),
    "array": lambda v: isinstance(v, list),
    "object": lambda v: isinstance(v, dict),
}

_UNSUPPORTED = ("patternProperties", "dependentSchemas", "if", "not", "contains", "pattern")


class Schema:
    """The API's ``$defs`` and the classes generated for them."""

    def __init__(self, defs: Dict[str, Any]):
        self.defs = defs
        self.classes: Dict[str, type] = {}

    def resolve(self, ref: str) -> Any:
        prefix = "#/$defs/"
        if not ref.startswith(prefix) or ref[len(prefix):] not in self.defs:
            raise SchemaError(f"unknown reference {ref}")
        return self.defs[ref[len(prefix):]]

    # -- validation ----------------------------------------------------------------------

    def errors(self, schema: Any, value: Any, path: str):
        """The first reason ``value`` does not match ``schema``, as (path, message), or None."""
        if schema is True or schema == {}:
            return None
        if schema is False:
            return (path, "no value is allowed here")
        for k in _UNSUPPORTED:
            if k in schema:
                return (path, f"the client's validator does not know `{k}`")
        if "$ref" in schema:
            e = self.errors(self.resolve(schema["$ref"]), value, path)
            if e:
                return e
        t = schema.get("type")
        if t is not None:
            types = t if isinstance(t, list) else [t]
            if not any(_TYPES[x](value) for x in types):
                return (path, f"expected {' or '.join(types)}, got {_show(value)}")
        if "const" in schema and not _same(value, schema["const"]):
            return (path, f"expected {schema['const']!r}, got {_show(value)}")
        if "enum" in schema and not any(_same(value, x) for x in schema["enum"]):
            return (path, f"expected one of {schema['enum']}, got {_show(value)}")
        if _TYPES["number"](value):
            if "minimum" in schema and value < schema["minimum"]:
                return (path, f"{value} is below the minimum {schema['minimum']}")
            if "maximum" in schema and value > schema["maximum"]:
                return (path, f"{value} is above the maximum {schema['maximum']}")
        if isinstance(value, list):
            e = self._array(schema, value, path)
            if e:
                return e
        if isinstance(value, dict):
            e = self._object(schema, value, path)
            if e:
                return e
        for sub in schema.get("allOf", []):
            e = self.errors(sub, value, path)
            if e:
                return e
        if "anyOf" in schema:
            errs = [self.errors(s, value, path) for s in schema["anyOf"]]
            if all(errs):
                return _best(errs, path, "matches none of the alternatives")
        if "oneOf" in schema:
            errs = [self.errors(s, value, path) for s in schema["oneOf"]]
            ok = sum(1 for e in errs if e is None)
            if ok == 0:
                return _best(errs, path, "matches none of the alternatives")
            if ok > 1:
                return (path, "matches more than one alternative")
        return None

    def _array(self, schema: Any, value: list, path: str):
        if "minItems" in schema and len(value) < schema["minItems"]:
            return (path, f"{len(value)} items, at least {schema['minItems']} expected")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            return (path, f"{len(value)} items, at most {schema['maxItems']} expected")
        prefix = schema.get("prefixItems", [])
        for i, (s, v) in enumerate(zip(prefix, value)):
            e = self.errors(s, v, f"{path}[{i}]")
            if e:
                return e
        items = schema.get("items")
        if items is not None:
            for i, v in enumerate(value[len(prefix):], start=len(prefix)):
                e = self.errors(items, v, f"{path}[{i}]")
                if e:
                    return e
        return None

    def _object(self, schema: Any, value: dict, path: str):
        props = schema.get("properties", {})
        for k in schema.get("required", []):
            if k not in value:
                return (path, f"missing `{k}`")
        for k, v in value.items():
            if k in props:
                e = self.errors(props[k], v, f"{path}.{k}")
                if e:
                    return e
            elif "additionalProperties" in schema:
                e = self.errors(schema["additionalProperties"], v, f"{path}.{k}")
                if e:
                    return (path, f"unknown field `{k}`") if schema["additionalProperties"] is False else e
        if schema.get("unevaluatedProperties") is False:
            known = self.evaluated(schema, value)
            extra = [k for k in value if k not in known]
            if extra:
                return (path, f"unknown field `{extra[0]}`")
        return None

    def evaluated(self, schema: Any, value: dict) -> set:
        """The property names ``schema`` and its matching subschemas describe (for
        ``unevaluatedProperties``)."""
        if not isinstance(schema, dict):
            return set()
        if "$ref" in schema:
            out = self.evaluated(self.resolve(schema["$ref"]), value)
        else:
            out = set()
        out |= set(schema.get("properties", {}))
        for s in schema.get("allOf", []):
            out |= self.evaluated(s, value)
        for k in ("anyOf", "oneOf"):
            for s in schema.get(k, []):
                if self.errors(s, value, "$") is None:
                    out |= self.evaluated(s, value)
        return out

    def check(self, schema: Any, value: Any, path: str) -> None:
        e = self.errors(schema, value, path)
        if e:
            raise SchemaError(e[1], e[0], value)

    # -- conversion ----------------------------------------------------------------------

    def build(self, schema: Any, value: Any, path: str) -> Any:
        """``value`` (already validated) as the generated classes: objects of a ``$defs`` type
        as its class, string enums as their Enum, lists element by element."""
        if not isinstance(schema, dict):
            return value
        if "$ref" in schema:
            name = schema["$ref"].rsplit("/", 1)[-1]
            cls = self.classes.get(name)
            if cls is not None and issubclass(cls, enum.Enum):
                return cls(value)
            if cls is not None:
                return cls._build(value, path)
            return self.build(self.resolve(schema["$ref"]), value, path)
        for k in ("anyOf", "oneOf"):
            if k in schema:
                for s in schema[k]:
                    if self.errors(s, value, path) is None:
                        return self.build(s, value, path)
        if isinstance(value, list):
            prefix = schema.get("prefixItems", [])
            items = schema.get("items", True)
            return [
                self.build(prefix[i] if i < len(prefix) else items, v, f"{path}[{i}]")
                for i, v in enumerate(value)
            ]
        return value


def _same(a: Any, b: Any) -> bool:
    return a == b and type(a) is type(b) or (
        _TYPES["number"](a) and _TYPES["number"](b) and a == b
    )


def _show(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 80 else s[:77] + "..."


def _best(errs, path, fallback):
    """The most telling of the alternatives' errors: the deepest one."""
    real = [e for e in errs if e]
    if not real:
        return (path, fallback)
    deepest = max(real, key=lambda e: e[0].count(".") + e[0].count("["))
    if deepest[0] == path:
        return (path, fallback)
    return deepest


class Message:
    """Base of the generated classes: ``from_json`` validates against the class's schema and
    converts; ``to_json`` gives the JSON back (fields left ``None`` that the schema does not
    require are left out)."""

    _SCHEMA_REF: ClassVar[Dict[str, Any]] = {}
    _API: ClassVar[Optional[Schema]] = None

    @classmethod
    def from_json(cls, value: Any, path: Optional[str] = None) -> Any:
        where = path or cls.__name__
        cls._API.check(cls._SCHEMA_REF, value, where)
        return cls._build(value, where)

    @classmethod
    def _schema(cls) -> Dict[str, Any]:
        s = cls._SCHEMA_REF
        return cls._API.resolve(s["$ref"]) if "$ref" in s else s

    @classmethod
    def _build(cls, value: Any, path: str) -> Any:
        props = cls._schema().get("properties", {})
        kwargs = {}
        for f in dataclasses.fields(cls):
            key = f.metadata.get("json", f.name)
            if key in value:
                kwargs[f.name] = cls._API.build(props.get(key, True), value[key], f"{path}.{key}")
        obj = cls(**kwargs)
        object.__setattr__(obj, "_json", value)
        return obj

    def to_json(self) -> Dict[str, Any]:
        required = set(self._schema().get("required", []))
        out: Dict[str, Any] = {}
        for f in dataclasses.fields(self):
            key = f.metadata.get("json", f.name)
            v = getattr(self, f.name)
            if v is None and key not in required:
                continue
            out[key] = _to_json(v)
        return out


class Union:
    """Base of a tagged union's generated class (``Event``, ``Request``, ``InjectedFault``):
    ``from_json`` picks the variant by its tag."""

    _TAG: ClassVar[str] = ""
    _VARIANTS: ClassVar[Dict[str, type]] = {}
    _SCHEMA_REF: ClassVar[Dict[str, Any]] = {}
    _API: ClassVar[Optional[Schema]] = None

    @classmethod
    def from_json(cls, value: Any, path: Optional[str] = None) -> Any:
        where = path or cls.__name__
        cls._API.check(cls._SCHEMA_REF, value, where)
        return cls._build(value, where)

    @classmethod
    def _build(cls, value: Any, path: str) -> Any:
        return cls._VARIANTS[value[cls._TAG]]._build(value, path)


def _to_json(v: Any) -> Any:
    if isinstance(v, (Message,)):
        return v.to_json()
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, list):
        return [_to_json(x) for x in v]
    if isinstance(v, dict):
        return {k: _to_json(x) for k, x in v.items()}
    return v
