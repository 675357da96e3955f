"""The one id format of every run: ``<prefix>-<ms since epoch, 12 hex>-<8 random hex>``.

Sorting by id sorts by creation time, and the time in an id tells its age without reading a record.
"""

from __future__ import annotations

import re
import secrets
import time

#: The id prefix of each kind of run.
JOB, POLICY, BC_RUN, EVALUATION, OBJECT = "job", "pol", "bc", "eval", "obj"


def new_run_id(prefix: str) -> str:
    """A fresh id of the kind ``prefix`` (``JOB``, ``POLICY``, …): unique, sorting by creation time."""
    return f"{prefix}-{int(time.time() * 1000):012x}-{secrets.token_hex(4)}"


def run_id_pattern(prefix: str) -> str:
    """The regular expression an id of kind ``prefix`` matches (what the API's path parameters declare)."""
    return rf"^{re.escape(prefix)}-[0-9a-f]{{12}}-[0-9a-f]{{8}}$"


def run_age_s(run_id: str) -> float:
    """Seconds since ``run_id`` was made (from the time in it)."""
    return time.time() - int(run_id.split("-")[1], 16) / 1000
