"""The scenario key tables of ``scenarios/README.md`` and ``scenario.schema.json``, made from the schema.

Every key, type, default, limit and meaning is stated once, in the models of :mod:`oavc.scenario`
(and in the options models of the built-in plug-ins and effects). This module renders them: the
JSON Schema (``oavc schema``) and Markdown tables (``oavc schema --markdown``) that sit in the
README between :data:`BEGIN` and :data:`END`. ``oavc schema --write`` rewrites both committed
files; the tests fail when either differs from what the models say.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from oavc.errors import InputError
from oavc.scenario import json_schema

__all__ = ["BEGIN", "END", "markdown", "schema_text", "splice", "write"]

BEGIN = "<!-- BEGIN KEYS: generated from oavc/scenario.py by `oavc schema --write`; do not edit -->"
END = "<!-- END KEYS -->"
SCHEMA_FILE = "scenario.schema.json"
README_FILE = "README.md"

_SCALARS = {"number": "float", "integer": "int", "string": "string", "boolean": "bool"}


def schema_text() -> str:
    """The JSON Schema of a scenario file as committed (2-space indent, trailing newline)."""
    return json.dumps(json_schema(), indent=2) + "\n"


def _resolve(schema: dict, defs: dict) -> dict:
    while "$ref" in schema:
        schema = defs[schema["$ref"].rsplit("/", 1)[-1]]
    return schema


def _branch(schema: dict) -> dict:
    """The non-null branch of an optional value (TOML has no null: such a key is left out)."""
    options = [s for s in schema.get("anyOf", [schema]) if s.get("type") != "null"]
    return options[0] if len(options) == 1 else schema


def _is_table(schema: dict, defs: dict) -> bool:
    return "properties" in _resolve(_branch(schema), defs)


def _table_items(schema: dict, defs: dict) -> dict | None:
    """The model of an array of tables (``[[section.key]]`` in TOML), or None."""
    schema = _branch(schema)
    if schema.get("type") != "array" or "$ref" not in schema.get("items", {}):
        return None
    items = _resolve(schema["items"], defs)
    return items if "properties" in items else None


def _type(schema: dict) -> str:
    schema = _branch(schema)
    if "anyOf" in schema:
        return " | ".join(_type(s) for s in schema["anyOf"])
    if "enum" in schema:
        return " | ".join(json.dumps(v) for v in schema["enum"])
    kind = schema.get("type")
    if kind == "array":
        title = schema.get("title", "")
        if title.startswith("["):
            return title
        if "prefixItems" in schema:
            return "[" + ", ".join(_type(s) for s in schema["prefixItems"]) + "]"
        return "[" + _type(schema.get("items", {})) + ", ...]"
    if kind == "object":
        return "table"
    return _SCALARS.get(kind, "any")


def _number(value: float) -> str:
    return f"{value:g}"


def _limits(schema: dict) -> str:
    schema = _branch(schema)
    low = (
        f"> {_number(schema['exclusiveMinimum'])}"
        if "exclusiveMinimum" in schema
        else f">= {_number(schema['minimum'])}"
        if "minimum" in schema
        else ""
    )
    high = (
        f"< {_number(schema['exclusiveMaximum'])}"
        if "exclusiveMaximum" in schema
        else f"<= {_number(schema['maximum'])}"
        if "maximum" in schema
        else ""
    )
    if schema.get("type") == "integer" and "minimum" in schema and "maximum" in schema:
        return f"{schema['minimum']}..{schema['maximum']}"
    if schema.get("minLength"):
        return "non-empty"
    return ", ".join(part for part in (low, high) if part)


def _toml(value: Any) -> str:
    if value is None:
        return "absent"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{}" if not value else json.dumps(value)
    return repr(value)


def _cell(text: str) -> str:
    return " ".join(text.replace("|", "\\|").split())


def _table(schema: dict, defs: dict) -> list[str]:
    """Rows of the scalar (non-table) keys of one table."""
    rows = []
    required = set(schema.get("required", []))
    for key, field in schema.get("properties", {}).items():
        if _is_table(field, defs):
            continue
        default = "required" if key in required else _toml(field.get("default"))
        kind = "tables" if _table_items(field, defs) is not None else _type(field)
        cells = [f"`{key}`", kind, default, _limits(field), field.get("description", "")]
        rows.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    if not rows:
        return []
    return ["| key | type | default | limits | meaning |", "|---|---|---|---|---|", *rows, ""]


def _description(field: dict, model: dict) -> list[str]:
    """The table's own docstring, or (when that only names the table) what its key says."""
    text = model.get("description", "")
    if not text or text.lstrip("`").startswith("["):  # "[disturbances.wind]": a bare tag
        text = field.get("description", "")
    text = text.replace("``", "`")
    return [text[:1].upper() + text[1:], ""] if text else []


def _section(
    path: str, field: dict, schema: dict, defs: dict, note: str, level: int = 3
) -> list[str]:
    """One TOML table (``field`` holds it, ``schema`` is its model) and the tables inside it."""
    lines = [f"{'#' * level} `[{path}]`{note}", "", *_description(field, schema)]
    lines += _table(schema, defs)
    required = set(schema.get("required", []))
    for key, field in schema.get("properties", {}).items():
        if _is_table(field, defs):
            inner = _resolve(_branch(field), defs)
            sub_note = " (required)" if key in required else " (optional; absent: off)"
            if "properties" not in inner or not inner["properties"]:
                sub_note = " (optional)"
            lines += _section(f"{path}.{key}", field, inner, defs, sub_note, level)
        items = _table_items(field, defs)
        if items is not None:
            most = field.get("maxItems")
            count = f"any number up to {most}" if most else "any number"
            lines += [f"{'#' * level} `[[{path}.{key}]]` (optional; {count})", ""]
            lines += _description({}, items) + _table(items, defs)
    if not schema.get("properties"):
        lines += ["No keys yet.", ""]
    return lines


def _plugin_options(kind: str, section: dict, defs: dict) -> list[str]:
    """``[KIND.options]``: one table per built-in plug-in (the schema's if/then on ``name``)."""
    lines = [
        f"### `[{kind}.options]` (optional)",
        "",
        f"The named {kind}'s own options, validated by its options model when the run is "
        f"prepared. When `--{kind}` (or a batch) names another {kind} than the file, the file's "
        f"`[{kind}.options]` is not applied: it belonged to the other one.",
        "",
    ]
    bare = []
    for rule in section.get("allOf", []):
        name = rule["if"]["properties"]["name"]["const"]
        options = _resolve(rule["then"]["properties"]["options"], defs)
        table = _table(options, defs)
        if table:
            lines += [f"#### {kind} `{name}`", "", *table]
        else:
            bare.append(f"`{name}`")
    if bare:
        lines += [f"Built-in {kind}s that take no options: {', '.join(bare)}.", ""]
    return lines


def markdown() -> str:
    """The README's key tables: every table of a scenario file, then the plug-ins' options."""
    schema = json_schema()
    defs = schema.get("$defs", {})
    lines = ["### Top level (all required)", "", *_table(schema, defs)]
    required = set(schema.get("required", []))
    for key, field in schema["properties"].items():
        if not _is_table(field, defs):
            continue
        note = " (required)" if key in required else " (optional)"
        section = _resolve(field, defs)
        lines += _section(key, field, section, defs, note)
        if key in ("planner", "controller"):
            lines += _plugin_options(key, section, defs)
    return "\n".join(lines).rstrip() + "\n"


def splice(readme: str, tables: str) -> str:
    """``readme`` with the text between :data:`BEGIN` and :data:`END` replaced by ``tables``.

    Raises
    ------
    ValueError
        If the markers are missing or out of order.
    """
    start, end = readme.find(BEGIN), readme.find(END)
    if start < 0 or end < start:
        raise ValueError(f"the README needs the lines {BEGIN!r} and {END!r}, in that order")
    return readme[: start + len(BEGIN)] + "\n\n" + tables + "\n" + readme[end:]


def write(folder: Path) -> list[Path]:
    """Rewrite ``folder/scenario.schema.json`` and the key tables of ``folder/README.md``.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    oavc.errors.InputError
        If ``folder/README.md`` is missing or lacks the markers (nothing is written then).
    """
    schema_path, readme_path = Path(folder) / SCHEMA_FILE, Path(folder) / README_FILE
    if not readme_path.is_file():
        raise InputError(str(readme_path), "<file>", "not found")
    try:
        readme = splice(readme_path.read_text(encoding="utf-8"), markdown())
    except ValueError as error:
        raise InputError(str(readme_path), "<file>", str(error)) from None
    schema_path.write_text(schema_text(), encoding="utf-8")
    readme_path.write_text(readme, encoding="utf-8")
    return [schema_path, readme_path]
