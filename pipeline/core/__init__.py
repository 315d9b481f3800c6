"""Core: what every stage stands on — the one error type, atomic file writes, audio and video
reading, and resampling onto the audio clock.

Consumes files and arrays; produces :class:`~pipeline.core.errors.FacelabError`, atomically
written files, :class:`~pipeline.core.audio.Audio` at the analysis rate, decoded video frames and
resampled per-frame data. Imports no stage and no format (an import contract enforces it).
"""
