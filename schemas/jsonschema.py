"""JSON Schemas of the messages, in the subset the Foxglove web app accepts.

Foxglove decodes JSON-encoded MCAP channels with the channel's JSON Schema
and rejects (or mis-renders) schemas using references, combinators, null,
enumerations, tuple arrays or nested arrays. :func:`foxglove_schema` inlines
msgspec's ``$ref``/``$defs``; :func:`check_foxglove_schema` lists what would
break. The config inputs (scenario, encounter) are not recorded, so their
schemas are plain msgspec output and may use tagged unions.
"""

import copy
import json
import pathlib
from typing import Any

import msgspec

from uav_aca.schemas.encounter import Encounter
from uav_aca.schemas.topics import RECORDED_TYPES
from uav_aca.schemas.scenario import Scenario

__all__ = [
    "INPUT_TYPES",
    "check_foxglove_schema",
    "foxglove_schema",
    "write_schemas",
]

INPUT_TYPES: tuple[type, ...] = (Scenario, Encounter)
"""Config/input types whose schemas :func:`write_schemas` also writes."""

_DEFS_PREFIX = "#/$defs/"
# Keywords whose values are data, not subschemas: never walked.
_DATA_KEYWORDS = frozenset({"default", "examples", "enum", "const", "discriminator"})


def _inline(node: Any, defs: dict[str, Any], stack: tuple[str, ...]) -> Any:
    if isinstance(node, list):
        return [_inline(item, defs, stack) for item in node]
    if not isinstance(node, dict):
        return node
    out: dict[str, Any] = {}
    ref = node.get("$ref")
    if ref is not None:
        if not isinstance(ref, str) or not ref.startswith(_DEFS_PREFIX):
            raise ValueError(f"cannot inline non-local $ref {ref!r}")
        name = ref[len(_DEFS_PREFIX):]
        if name in stack:
            raise ValueError(
                f"recursive type {' -> '.join((*stack, name))} cannot be inlined"
            )
        if name not in defs:
            raise ValueError(f"$ref {ref!r} has no definition")
        out.update(_inline(defs[name], defs, (*stack, name)))
    for k, v in node.items():
        if k == "$ref":
            continue
        # Keywords next to a $ref (e.g. a field description) override the
        # referenced definition's (e.g. its docstring).
        out[k] = copy.deepcopy(v) if k in _DATA_KEYWORDS else _inline(v, defs, stack)
    return out


def foxglove_schema(tp: Any) -> dict[str, Any]:
    """``msgspec.json.schema(tp)`` with every ``$ref`` inlined, no ``$defs``.

    The root is the type's own object schema (``"type": "object"``) with its
    ``title`` and ``description``. Raises ``ValueError`` for recursive types.
    """
    schema = msgspec.json.schema(tp)
    defs = schema.pop("$defs", {})
    result = _inline(schema, defs, ())
    if not isinstance(result, dict):
        raise ValueError(f"schema of {tp!r} is not an object schema")
    return result


def _types(node: dict[str, Any]) -> list[Any]:
    t = node.get("type")
    if t is None:
        return []
    return list(t) if isinstance(t, list) else [t]


def _check(node: Any, path: str, out: list[str]) -> None:
    if not isinstance(node, dict):
        out.append(f"{path}: subschema is not an object")
        return
    for kw in ("$ref", "$defs", "definitions"):
        if kw in node:
            out.append(f"{path}: uses {kw}")
    for kw in ("anyOf", "oneOf", "allOf"):
        if kw in node:
            out.append(f"{path}: uses {kw}")
    types = _types(node)
    if "null" in types:
        out.append(f"{path}: allows null")
    for kw in ("enum", "const"):
        if kw in node:
            out.append(f"{path}: uses {kw}")
    if "prefixItems" in node:
        out.append(f"{path}: uses prefixItems (tuple)")
    items = node.get("items")
    if isinstance(items, list):
        out.append(f"{path}: items is a list (tuple)")
    elif isinstance(items, dict) and "array" in _types(items):
        out.append(f"{path}: nested array (items is an array)")

    # Recurse into every subschema position.
    for kw in ("properties", "patternProperties", "$defs", "definitions"):
        sub = node.get(kw)
        if isinstance(sub, dict):
            for name, child in sub.items():
                _check(child, f"{path}.{kw}.{name}", out)
    for kw in ("items", "additionalProperties", "additionalItems", "not", "contains"):
        sub = node.get(kw)
        if isinstance(sub, dict):
            _check(sub, f"{path}.{kw}", out)
        elif isinstance(sub, list):
            for i, child in enumerate(sub):
                _check(child, f"{path}.{kw}[{i}]", out)
    for kw in ("anyOf", "oneOf", "allOf", "prefixItems"):
        sub = node.get(kw)
        if isinstance(sub, list):
            for i, child in enumerate(sub):
                _check(child, f"{path}.{kw}[{i}]", out)


def check_foxglove_schema(schema: dict[str, Any]) -> list[str]:
    """Violations of the Foxglove-accepted JSON Schema subset ([] if none).

    Rules: root ``"type": "object"``; no ``$ref``/``$defs``; no
    ``anyOf``/``oneOf``/``allOf``; no ``null`` type; no ``enum``/``const``;
    no ``prefixItems`` (or tuple-form ``items``); no nested arrays.
    """
    violations: list[str] = []
    if not isinstance(schema, dict):
        return ["$: schema is not an object"]
    if schema.get("type") != "object":
        violations.append(f"$: root type must be 'object', got {schema.get('type')!r}")
    _check(schema, "$", violations)
    return violations


def write_schemas(directory: str | pathlib.Path) -> list[pathlib.Path]:
    """Write ``<TypeName>.json`` for every message and input type.

    Message schemas are Foxglove-safe (inlined and checked; a violation is a
    ``ValueError``); input schemas are plain ``msgspec.json.schema``. Creates
    ``directory`` if needed and returns the written paths.
    """
    out_dir = pathlib.Path(directory)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[pathlib.Path] = []
    for tp in RECORDED_TYPES:
        schema = foxglove_schema(tp)
        violations = check_foxglove_schema(schema)
        if violations:
            raise ValueError(
                f"{tp.__name__} schema is not Foxglove-safe: " + "; ".join(violations)
            )
        written.append(_write(out_dir / f"{tp.__name__}.json", schema))
    for tp in INPUT_TYPES:
        written.append(_write(out_dir / f"{tp.__name__}.json", msgspec.json.schema(tp)))
    return written


def _write(path: pathlib.Path, schema: dict[str, Any]) -> pathlib.Path:
    path.write_text(json.dumps(schema, indent=2) + "\n", encoding="utf-8")
    return path
