"""Test setup: offline Menagerie models and headless rendering, before MuJoCo is imported."""

import os
from pathlib import Path

_MENAGERIE = Path(__file__).resolve().parents[2] / "shared" / "menagerie"
if "MENAGERIE_ROOT" not in os.environ and _MENAGERIE.is_dir():
    os.environ["MENAGERIE_ROOT"] = str(_MENAGERIE)
os.environ.setdefault("MUJOCO_GL", "egl")
