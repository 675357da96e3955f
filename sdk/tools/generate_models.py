"""Write ``dexfactory_sdk/models.py`` from the API's contract, ``openapi/openapi.json``.

    python sdk/tools/generate_models.py          # rewrite the models
    python sdk/tools/generate_models.py --check  # exit 1 when they are not what the contract gives

Standard library only (plus ``ruff format``, the project's pinned formatter, for the layout), so the result
depends on nothing but the document: ``tests/sdk/test_models.py`` regenerates it and fails when the committed
file differs. Every ``components.schemas`` entry becomes a pydantic model (or a ``Literal`` alias for a string
enum) with the same fields, the same required ones, the same defaults and the same bounds; models accept
fields they do not know (a newer server may add some) and serialize by the wire names (``yield``).
"""

from __future__ import annotations

import argparse
import json
import keyword
import subprocess
import sys
from pathlib import Path
from typing import Any

SDK = Path(__file__).resolve().parent.parent
SCHEMA = SDK.parent / "openapi" / "openapi.json"
OUT = SDK / "dexfactory_sdk" / "models.py"

#: Field names that would shadow pydantic's BaseModel API; they get a trailing underscore and an alias.
RESERVED = {"copy", "dict", "json", "schema", "construct", "validate", "fields", "model_config", "model_fields"}

CONSTRAINTS = {
    "minimum": "ge",
    "maximum": "le",
    "exclusiveMinimum": "gt",
    "exclusiveMaximum": "lt",
    "minLength": "min_length",
    "maxLength": "max_length",
    "pattern": "pattern",
    "minItems": "min_length",
    "maxItems": "max_length",
}

HEADER = '''"""Request and response models of the dexfactory API, generated from ``openapi/openapi.json`` by
``sdk/tools/generate_models.py``: do not edit by hand (``tests/sdk/test_models.py`` fails when this file and
the contract differ). Field names, required fields, defaults and bounds are the contract's."""
# ruff: noqa: E501

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal, cast

from pydantic import BaseModel, ConfigDict, Field


class ApiModel(BaseModel):
    """Base of every model: unknown fields are kept (a newer server may send more), wire names are used
    for input and output (``yield``), and request bodies are sent with only the fields that were set."""

    model_config = ConfigDict(extra="allow", populate_by_name=True, serialize_by_alias=True)
'''


def _ref(schema: dict[str, Any]) -> str:
    return str(schema["$ref"]).rsplit("/", 1)[-1]


def _number(value: Any, integer: bool) -> str:
    if integer and isinstance(value, float) and value.is_integer():
        return str(int(value))
    return repr(value)


def _constraints(schema: dict[str, Any]) -> list[str]:
    integer = schema.get("type") == "integer"
    out = []
    for key, kw in CONSTRAINTS.items():
        if key not in schema or (key in {"minItems", "maxItems"} and "prefixItems" in schema):
            continue
        value = schema[key]
        out.append(f"{kw}={json.dumps(value) if kw == 'pattern' else _number(value, integer)}")
    return out


def _nested(schema: dict[str, Any]) -> str:
    """The annotation of a schema inside another (an anyOf member, items, values): bounds in Annotated."""
    bounds = _constraints(schema)
    annotation = _annotation(schema)
    return f"Annotated[{annotation}, Field({', '.join(bounds)})]" if bounds else annotation


def _annotation(schema: dict[str, Any]) -> str:
    if "$ref" in schema:
        return _ref(schema)
    if "const" in schema:
        return f"Literal[{json.dumps(schema['const'])}]"
    if "enum" in schema:
        return f"Literal[{', '.join(json.dumps(v) for v in schema['enum'])}]"
    for union in ("anyOf", "oneOf"):
        if union in schema:
            members = " | ".join(_nested(s) for s in schema[union])
            if "discriminator" in schema:
                name = schema["discriminator"]["propertyName"]
                return f"Annotated[{members}, Field(discriminator={json.dumps(name)})]"
            return members
    kind = schema.get("type")
    if isinstance(kind, list):
        return " | ".join(_annotation({**schema, "type": k}) for k in kind)
    if kind == "array":
        if "prefixItems" in schema:
            return f"tuple[{', '.join(_nested(s) for s in schema['prefixItems'])}]"
        return f"list[{_nested(schema['items']) if 'items' in schema else 'Any'}]"
    if kind == "object":
        values = schema.get("additionalProperties")
        value = _nested(values) if isinstance(values, dict) else "Any"
        key = _annotation(schema["propertyNames"]) if "propertyNames" in schema else "str"
        return f"dict[{key}, {value}]"
    if kind == "string":
        return "datetime" if schema.get("format") == "date-time" else "str"
    return {"integer": "int", "number": "float", "boolean": "bool", "null": "None"}.get(str(kind), "Any")


def _nullable(annotation: str) -> bool:
    return annotation == "Any" or annotation.endswith("| None") or annotation == "None"


def _field(name: str, schema: dict[str, Any], required: bool) -> str:
    attribute = name
    if keyword.iskeyword(name) or name in RESERVED or not name.isidentifier():
        attribute = name + "_"
    annotation = _annotation(schema)
    args = _constraints(schema)
    if attribute != name:
        args.append(f"alias={json.dumps(name)}")
    if "description" in schema:
        args.append(f"description={json.dumps(schema['description'], ensure_ascii=False)}")
    if required:
        return f"    {attribute}: {annotation}" + (f" = Field({', '.join(args)})" if args else "")
    if "default" in schema:
        default = schema["default"]
        if isinstance(default, dict | list) and default:  # e.g. a nested model's defaults: parsed per instance
            args[:0] = [f"default=cast(Any, {default!r})", "validate_default=True"]
        else:
            args[:0] = [f"default={default!r}"]
    elif schema.get("type") == "array":  # a default_factory on the server: not in the schema
        args[:0] = ["default_factory=list"]
    elif schema.get("type") == "object":
        args[:0] = ["default_factory=dict"]
    else:
        args[:0] = ["default=None"]
        annotation = annotation if _nullable(annotation) else f"{annotation} | None"
    if args == ["default=None"]:
        return f"    {attribute}: {annotation} = None"
    if len(args) == 1 and args[0].startswith("default=") and "cast(" not in args[0]:
        return f"    {attribute}: {annotation} = {args[0].removeprefix('default=')}"
    return f"    {attribute}: {annotation} = Field({', '.join(args)})"


def _docstring(text: str) -> str:
    body = "\n".join(line.rstrip() for line in text.replace("\\", "\\\\").replace('"""', '\\"\\"\\"').splitlines())
    return f'    """{body}"""'


def _refs(schema: Any) -> set[str]:
    if isinstance(schema, dict):
        found = {_ref(schema)} if "$ref" in schema else set()
        for value in schema.values():
            found |= _refs(value)
        return found
    if isinstance(schema, list):
        return set().union(*(_refs(v) for v in schema)) if schema else set()
    return set()


def _order(schemas: dict[str, Any]) -> list[str]:
    """Names with what each refers to first (alphabetical otherwise), so every class exists before use."""
    done: list[str] = []
    visiting: set[str] = set()

    def visit(name: str) -> None:
        if name in done or name in visiting:
            return
        visiting.add(name)
        for dep in sorted(_refs(schemas[name])):
            visit(dep)
        visiting.discard(name)
        done.append(name)

    for name in sorted(schemas):
        visit(name)
    return done


def render(document: dict[str, Any]) -> str:
    # FastAPI names a multipart form's schema Body_<operation>: a form, which the client sends field by field
    # (``Client.upload_object``), not a model.
    schemas: dict[str, Any] = {
        name: schema for name, schema in document["components"]["schemas"].items() if not name.startswith("Body_")
    }
    parts = [HEADER]
    for name in _order(schemas):
        schema = schemas[name]
        if schema.get("type") != "object":  # a named enum (RunStatus): a Literal alias
            parts.append(f"{name} = {_annotation(schema)}\n")
            continue
        lines = [f"class {name}(ApiModel):"]
        if schema.get("description"):
            lines.append(_docstring(schema["description"]))
            lines.append("")
        required = set(schema.get("required", []))
        properties = schema.get("properties", {})
        # required first, each group in the contract's order (alphabetical there)
        ordered = [p for p in properties if p in required] + [p for p in properties if p not in required]
        lines += [_field(p, properties[p], p in required) for p in ordered]
        if not properties:
            lines.append("    pass")
        parts.append("\n".join(lines) + "\n")
    parts.append(f"__all__ = {sorted(['ApiModel', *schemas])!r}\n")
    return _format("\n\n".join(parts))


def _format(source: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "ruff", "format", "--stdin-filename", str(OUT), "-"],
        input=source,
        capture_output=True,
        text=True,
        check=True,
        cwd=SDK.parent,
    )
    return done.stdout


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 when models.py is stale")
    parser.add_argument("--schema", type=Path, default=SCHEMA)
    args = parser.parse_args()
    text = render(json.loads(args.schema.read_text()))
    if args.check:
        if OUT.read_text() != text:
            print(f"{OUT} is stale: run python sdk/tools/generate_models.py", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
