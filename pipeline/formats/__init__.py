"""Formats: readers, writers and validators of the interchange files of shared/FORMATS.md, and the
one rule for their versioned ``format`` field.

Consumes files other labs' tools read and write (calibration YAML, markers TOML, recordings,
C3D, TextGrid, corpus, evaluation JSON, ``.fap``); produces checked dataclasses of them, and
writes them atomically. Imports no stage, only :mod:`pipeline.core` (an import contract enforces it).
"""
