"""Build the demo lab study (owned by the lead; this is the agreed signature)."""
from __future__ import annotations

from pathlib import Path


def build_demo(out: str | Path, *, utterances: int = 40, voices: int = 4, seed: int = 0,
               progress=None, cancel=None) -> Path:
    """Write a complete demo study to ``out`` and return its path (see docs/demo-lab.md)."""
    raise NotImplementedError("being written by the lead")
