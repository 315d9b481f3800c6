"""Tracking: stereo video of a speaker with markers → head-frame marker trajectories, and the
training corpus (the paper's section 2).

Consumes recording folders (FORMATS.md §3), the rig calibration and the marker layout; produces
detections, labelings, NCC tracks, their manual corrections, triangulated and head-motion-free
trajectories (C3D, FORMATS.md §4) and the corpus (FORMATS.md §6). Imports neither capture nor
speech (an import contract enforces it).
"""
