"""JSON of a pydantic model, with some of its fields already serialized.

Why: a generation job's spec is most of the bytes of its record and of the API's view of the job. POST
/jobs serializes the spec once (its digest needs that canonical JSON) and splices the text into both,
where pydantic would serialize the same spec three times per request.
"""

from __future__ import annotations

from typing import Any

import orjson
from pydantic import BaseModel


def model_json(model: BaseModel, **serialized: str) -> bytes:
    """``model.model_dump_json(by_alias=True)``, except that each field named in ``serialized`` is written as
    the JSON text given for it, which must be that field's own ``model_dump_json()``."""
    plain = model.model_dump(mode="json", by_alias=True, exclude=set(serialized))
    fields: dict[str, Any] = {}
    for name, info in type(model).model_fields.items():  # declaration order, as pydantic writes them
        key = info.serialization_alias or info.alias or name
        if name in serialized:
            fields[key] = orjson.Fragment(serialized[name])
        elif key in plain:
            fields[key] = plain[key]
    return orjson.dumps(fields)
