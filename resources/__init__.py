"""Data shipped with facelab: marker layout, Turkish sentences, phone set, the face Mike."""
from __future__ import annotations

from pathlib import Path

RESOURCES_DIR = Path(__file__).resolve().parent


def resource_path(name: str) -> Path:
    """Path of a shipped resource file, e.g. ``resource_path("markers.toml")``."""
    return RESOURCES_DIR / name
