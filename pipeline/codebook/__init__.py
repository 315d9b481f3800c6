"""Codebook: the paper's speech-to-face model — PCA of marker displacements, the context-phone
codebook, the visual phoneme similarity matrix, synthesis and smoothing, and the model file
(sections 3.1 and 3.3–3.6).

Consumes a corpus (FORMATS.md §6) and utterance audio with its alignment; produces a trained
model and synthesized PC and marker trajectories.
"""
