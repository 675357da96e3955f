"""The one strictness every spec shares: what a request body, a spec file or a config section may hold."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class StrictSpec(BaseModel):
    """A spec: unknown fields refused, immutable once made, no NaN or infinity, and no coercion — a value of
    the wrong JSON type is refused as the schema says ("2" is not 2, true is not 1, 0 is not false); tuples
    still come from JSON arrays (``Field(strict=False)`` on them)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)
