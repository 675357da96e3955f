"""Numbers as JSON Schema reads them: a number with no fraction (``16.0``, ``1e3``) is an integer.

The specs are strict (a string is not a number), and pydantic's strict ``int`` refuses every float. The
published schema's ``integer`` does not, and clients send such numbers: a browser's JavaScript, YAML writers,
a fuzzer. The API reads request bodies this way (``services.api.api.json_body``) and the CLI reads spec files
this way before its local check (``dexfactory.spec_files.read_spec_file``), so both accept the same files; a
strict ``float`` field takes the int as well, and nothing else changes.
"""

from __future__ import annotations

import json
from typing import Any


def schema_number(value: float) -> int | float:
    """``value`` as an int when it has no fraction (``3.0``), else as it is (``2.5``, ``inf``, ``nan``)."""
    return int(value) if value.is_integer() else value


def loads(text: str | bytes) -> Any:
    """``json.loads`` with integral floats (``3.0``, ``1e3``) as ints."""
    return json.loads(text, parse_float=lambda token: schema_number(float(token)))


def integral_floats(data: Any) -> Any:
    """Parsed data (YAML's, say) with every integral float in it, however deep, as an int."""
    if isinstance(data, float):
        return schema_number(data)
    if isinstance(data, dict):
        return {key: integral_floats(value) for key, value in data.items()}
    if isinstance(data, list):
        return [integral_floats(value) for value in data]
    return data
