"""The demo lab: realistic recordings of a speaker with markers, with known ground truth.

Consumes a seed and a few sizes; produces a study folder as a lab would record it, plus its truth.
No product package imports it (an import contract enforces it).
"""
