"""Readers, writers and validators for the interchange formats of shared/FORMATS.md."""
