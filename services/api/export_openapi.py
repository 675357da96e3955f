"""Write the committed OpenAPI document: ``python -m services.api.export_openapi [path]``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from dexfactory.settings import Settings

DEFAULT_PATH = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"


def openapi_document() -> dict[str, Any]:
    from services.api.main import create_app

    # Default settings: nothing in the document depends on them, and no connection is made.
    document: dict[str, Any] = create_app(Settings()).openapi()
    return document


def render(document: dict[str, Any]) -> str:
    return json.dumps(document, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_PATH
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render(openapi_document()))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
