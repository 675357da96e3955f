"""Schemathesis hooks for ``bench/fuzz.py`` (loaded through ``SCHEMATHESIS_HOOKS``): the API's written rules.

OpenAPI bounds each field on its own. A few of the API's rules relate fields or name stored things, and no
schema can state them: a distribution's range against its field's range, the cost of a request as a product
of fields (trajectories × attempts, evaluations × shapes), a record that must exist (a dataset to train on,
a source to import), an Idempotency-Key reused with another body (the IETF draft's 422). A schema-valid
request that breaks one is rightly refused, and the built-in ``positive_data_acceptance`` calls that a
failure. So it is replaced by ``positive_data_acceptance_by_rules``: the same check, except that a 422 whose
every error is a written rule — pydantic's ``value_error`` type, which validators and the routes' own checks
raise, and which no schema mismatch (a wrong type, a missing or extra field, an unknown tag) produces — is
accepted and logged to ``$DEXFACTORY_FUZZ_RULES`` (JSON lines), so ``bench/fuzz.py`` can count them.
"""

from __future__ import annotations

import json
import os
from typing import Any

import schemathesis
from schemathesis.openapi.checks import RejectedPositiveData
from schemathesis.specs.openapi.checks import positive_data_acceptance

RULE_ERROR_TYPE = "value_error"


def rule_messages(status_code: int, body: Any) -> list[str] | None:
    """The messages of a 422 that names only written rules; None when it is anything else."""
    if status_code != 422 or not isinstance(body, dict):
        return None
    errors = body.get("detail")
    if not isinstance(errors, list) or not errors:
        return None
    if not all(isinstance(e, dict) and e.get("type") == RULE_ERROR_TYPE for e in errors):
        return None
    return [str(e.get("msg", "")) for e in errors]


@schemathesis.check
def positive_data_acceptance_by_rules(ctx: Any, response: Any, case: Any) -> bool | None:
    try:
        return positive_data_acceptance(ctx, response, case)
    except RejectedPositiveData:
        try:
            body = response.json()
        except ValueError:  # not JSON: no rule's 422, so the check's own failure stands
            body = None
        messages = rule_messages(response.status_code, body)
        if messages is None:
            raise
        log = os.environ.get("DEXFACTORY_FUZZ_RULES")
        if log:
            with open(log, "a") as f:
                f.write(json.dumps({"operation": case.operation.label, "messages": messages}) + "\n")
        return None
