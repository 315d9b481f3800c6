"""MPEG-4: FAPUs and FAPs from marker trajectories (the paper's section 4), the face model and
its FAP decoder, the playback clock and video export.

Consumes head-frame marker trajectories (measured or synthesized) and the neutral face; produces
FAP sequences (``.fap`` files), deformed face meshes and MP4 videos.
"""
