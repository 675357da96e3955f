"""What code made a record: the package version and, in a git checkout, the commit."""

from __future__ import annotations

import subprocess
from pathlib import Path

import dexfactory


def code_version() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
        commit = out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"dexfactory {dexfactory.__version__}" + (f" ({commit})" if commit else "")
