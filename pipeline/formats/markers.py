"""Marker layout ``markers.toml`` (FORMATS.md §2): colour classes and markers.

Consumes a TOML file; produces :class:`MarkerLayout`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ColorClass:
    """A sticker colour: hue range in degrees (0–360, may wrap: lo > hi) and minimum saturation 0–1."""
    name: str
    hue_deg: tuple[float, float]
    saturation_min: float


@dataclass(frozen=True)
class Marker:
    name: str
    color: str
    rigid: bool
    fdp: str
    neutral_mm: np.ndarray      # (3,) approximate neutral position, head frame, mm


@dataclass(frozen=True)
class MarkerLayout:
    colors: dict[str, ColorClass]
    markers: tuple[Marker, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.markers)

    @property
    def rigid_indices(self) -> np.ndarray:
        return np.array([i for i, m in enumerate(self.markers) if m.rigid], dtype=int)

    @property
    def speech_indices(self) -> np.ndarray:
        return np.array([i for i, m in enumerate(self.markers) if not m.rigid], dtype=int)

    @property
    def neutral_mm(self) -> np.ndarray:
        """(M, 3) neutral positions, head frame, mm."""
        return np.array([m.neutral_mm for m in self.markers], dtype=float).reshape(-1, 3)

    def index(self, name: str) -> int:
        for i, m in enumerate(self.markers):
            if m.name == name:
                return i
        raise KeyError(name)

    def by_fdp(self, fdp: str) -> Marker | None:
        for m in self.markers:
            if m.fdp == fdp:
                return m
        return None
