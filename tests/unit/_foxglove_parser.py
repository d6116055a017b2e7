"""The rules of Foxglove's JSON-Schema parser, ported to Python for the tests: the step at which Foxglove (and its
open-source fork Lichtblick) decides whether it can show a channel whose schema encoding is ``jsonschema``.

Two variants, each rule quoted from its source (TypeScript, MPL-2.0) beside its port:

- ``LICHTBLICK``: lichtblick-suite/lichtblick, packages/mcap-support/src/parseJsonSchema.ts at commit
  66adecb99ca4363b1028c750919c9046609f5c85 (2026-08-07);
- ``FOXGLOVE_STUDIO``: foxglove/studio, the same path at commit 9abf66535509a1bc62df53a3508e627415a620e3, the
  last open-source Foxglove Studio (stricter: an object needs ``properties``; every integer is uint32).

``parse_json_schema(schema, name, variant)`` returns the datatypes the parser builds (type name -> fields) or
raises ``FoxgloveParseError`` with the parser's own message. ``check_message`` is not a port: it checks that a
message's values have the types those datatypes declare (Foxglove's panels read them as declared, and a null
where a number is declared shows as nothing).
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from typing import Any

LICHTBLICK = "lichtblick"
FOXGLOVE_STUDIO = "foxglove-studio"
VARIANTS = (LICHTBLICK, FOXGLOVE_STUDIO)


class FoxgloveParseError(ValueError):
    """The parser threw: Foxglove cannot show the channel."""


@dataclass(frozen=True)
class Field:
    name: str
    type: str
    is_array: bool = False
    is_complex: bool = False
    is_constant: bool = False
    value: Any = None


def _js(value: Any) -> str:
    """JSON.stringify of a schema value as the error messages print it (undefined for a missing key)."""
    return "undefined" if value is _MISSING else json.dumps(value, separators=(",", ":"))


_MISSING = object()


def parse_json_schema(root: dict[str, Any], root_type_name: str, variant: str = LICHTBLICK) -> dict[str, list[Field]]:
    """Datatypes of ``root`` as the parser of ``variant`` builds them; ``FoxgloveParseError`` where it throws."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    datatypes: dict[str, list[Field]] = {}

    def integer(schema: dict[str, Any]) -> str:
        if variant == FOXGLOVE_STUDIO:
            # studio: `case "integer": fields.push({ name: fieldName, type: "uint32" });`
            return "uint32"
        # lichtblick: `(typeof fieldSchema.minimum === "number" && fieldSchema.minimum >= 0) ||
        #   (typeof fieldSchema.exclusiveMinimum === "number" && fieldSchema.exclusiveMinimum >= 0)
        #   ? "uint32" : "int32"`
        for key in ("minimum", "exclusiveMinimum"):
            bound = schema.get(key)
            if isinstance(bound, (int, float)) and not isinstance(bound, bool) and bound >= 0:
                return "uint32"
        return "int32"

    def add_fields(schema: dict[str, Any], type_name: str, key_path: list[str]) -> None:
        fields: list[Field] = []
        # `if (schema.type !== "object") { throw new Error(`Expected "type": "object" for schema ${typeName}, got
        #   ${JSON.stringify(schema.type)}`);`
        if schema.get("type", _MISSING) != "object":
            raise FoxgloveParseError(
                f'Expected "type": "object" for schema {type_name}, got {_js(schema.get("type", _MISSING))}')
        if variant == LICHTBLICK:
            # lichtblick: `const properties = (schema.properties ?? {}) as Record<string, Record<string, unknown>>;`
            properties = schema.get("properties")
            properties = {} if properties is None else properties
        else:
            # studio: `for (const [fieldName, fieldSchema] of Object.entries(schema.properties as Record<...>))`:
            # Object.entries(undefined) throws a TypeError
            if schema.get("properties") is None:
                raise FoxgloveParseError(
                    f"TypeError: Cannot convert undefined or null to object (properties of {type_name})")
            properties = schema["properties"]
        for field_name, field_schema in properties.items():
            path = ".".join([*key_path, field_name])
            # `if (Array.isArray(fieldSchema.oneOf)) { if (fieldSchema.oneOf.every((alternative) => typeof
            #   alternative.const === "number")) { ... fields.push({ name: alternative.title, type: "uint32",
            #   isConstant: true, value: alternative.const }); ... fields.push({ name: fieldName, type: "uint32" });
            #   continue; } else { throw new Error(`Unsupported type for ${...}: oneOf alternatives must have number
            #   values`);`
            if isinstance(field_schema.get("oneOf"), list):
                alternatives = field_schema["oneOf"]
                if all(isinstance(a.get("const"), (int, float)) and not isinstance(a.get("const"), bool)
                       for a in alternatives):
                    fields += [Field(a.get("title"), "uint32", is_constant=True, value=a["const"])
                               for a in alternatives]
                    fields.append(Field(field_name, "uint32"))
                    continue
                raise FoxgloveParseError(f"Unsupported type for {path}: oneOf alternatives must have number values")
            kind = field_schema.get("type", _MISSING)
            if kind == "boolean":
                # `case "boolean": fields.push({ name: fieldName, type: "bool" });`
                fields.append(Field(field_name, "bool"))
            elif kind == "string":
                # `case "string": switch (fieldSchema.contentEncoding) { case undefined: ... type: "string" ...
                #   case "base64": ... type: "uint8", isArray: true ... default: throw new Error(`Unsupported
                #   contentEncoding ${JSON.stringify(fieldSchema.contentEncoding)} in ${...}`);`
                encoding = field_schema.get("contentEncoding", _MISSING)
                if encoding is _MISSING:
                    fields.append(Field(field_name, "string"))
                elif encoding == "base64":
                    fields.append(Field(field_name, "uint8", is_array=True))
                else:
                    raise FoxgloveParseError(f"Unsupported contentEncoding {_js(encoding)} in {path}")
            elif kind == "number":
                # `case "number": fields.push({ name: fieldName, type: "float64" });`
                fields.append(Field(field_name, "float64"))
            elif kind == "integer":
                fields.append(Field(field_name, integer(field_schema)))
            elif kind == "object":
                # `case "object": { const nestedTypeName = `${typeName}.${fieldName}`; ... addFieldsRecursive(
                #   fieldSchema, nestedTypeName, keyPath.concat(fieldName)); ... isComplex: true`
                nested = f"{type_name}.{field_name}"
                add_fields(field_schema, nested, [*key_path, field_name])
                fields.append(Field(field_name, nested, is_complex=True))
            elif kind == "array":
                # `case "array": { const itemSchema = fieldSchema.items as Record<string, unknown>;
                #   switch (itemSchema.type) {`: no items throws a TypeError reading `.type` of undefined
                items = field_schema.get("items")
                if not isinstance(items, dict):
                    raise FoxgloveParseError(f"TypeError: Cannot read properties of undefined (reading 'type') "
                                             f"for {path}")
                item_kind = items.get("type", _MISSING)
                if item_kind == "boolean":
                    fields.append(Field(field_name, "bool", is_array=True))
                elif item_kind == "string":
                    # `if (itemSchema.contentEncoding != undefined) { throw new Error(`Unsupported contentEncoding
                    #   ${JSON.stringify(itemSchema.contentEncoding)} for array item ${...}`);`
                    if items.get("contentEncoding") is not None:
                        raise FoxgloveParseError(
                            f"Unsupported contentEncoding {_js(items['contentEncoding'])} for array item {path}")
                    fields.append(Field(field_name, "string", is_array=True))
                elif item_kind == "number":
                    fields.append(Field(field_name, "float64", is_array=True))
                elif item_kind == "integer":
                    fields.append(Field(field_name, integer(items), is_array=True))
                elif item_kind == "object":
                    nested = f"{type_name}.{field_name}"
                    add_fields(items, nested, [*key_path, field_name])
                    fields.append(Field(field_name, nested, is_array=True, is_complex=True))
                else:
                    # `default: throw new Error(`Unsupported type ${JSON.stringify(itemSchema.type)} for array item
                    #   ${keyPath.concat(fieldName).join(".")}`);`
                    raise FoxgloveParseError(f"Unsupported type {_js(item_kind)} for array item {path}")
            else:
                # `case "null": default: throw new Error(`Unsupported type ${JSON.stringify(fieldSchema.type)} for
                #   ${keyPath.concat(fieldName).join(".")}`);`
                raise FoxgloveParseError(f"Unsupported type {_js(kind)} for {path}")
        # `datatypes.set(typeName, { definitions: fields });`
        datatypes[type_name] = fields

    add_fields(root, root_type_name, [])
    return datatypes


_SCALARS = {
    "bool": lambda v: isinstance(v, bool),
    "string": lambda v: isinstance(v, str),
    "float64": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "int32": lambda v: isinstance(v, int) and not isinstance(v, bool) and -2**31 <= v < 2**31,
    "uint32": lambda v: isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**32,
}


def check_message(datatypes: dict[str, list[Field]], type_name: str, message: dict[str, Any]) -> list[str]:
    """Where ``message`` (parsed JSON) holds a value of another type than the datatypes declare: a list of
    ``path: problem`` (empty when every value is as declared). Keys the datatypes do not declare are not checked
    (the parser ignores them)."""
    problems: list[str] = []

    def check(type_name: str, value: dict[str, Any], path: str) -> None:
        for field in datatypes[type_name]:
            if field.is_constant or field.name not in value:
                continue
            item_path = f"{path}.{field.name}" if path else field.name
            item = value[field.name]
            if field.type == "uint8" and field.is_array:  # a base64 string the parser decodes
                try:
                    base64.b64decode(item, validate=True)
                except (TypeError, ValueError):
                    problems.append(f"{item_path}: not base64 text")
                continue
            items = item if field.is_array else [item]
            if field.is_array and not isinstance(item, list):
                problems.append(f"{item_path}: {item!r} is not an array")
                continue
            for i, element in enumerate(items):
                element_path = f"{item_path}[{i}]" if field.is_array else item_path
                if field.is_complex:
                    if isinstance(element, dict):
                        check(field.type, element, element_path)
                    else:
                        problems.append(f"{element_path}: {element!r} is not an object")
                elif not _SCALARS[field.type](element):
                    problems.append(f"{element_path}: {element!r} is not a {field.type}")

    check(type_name, message, "")
    return problems
