"""Live: streaming speech-to-face synthesis from a microphone or a file, and the live session.

Consumes 16 kHz audio in blocks and a trained model with the aligner; produces FAP frames as the
speech arrives, and saved live takes (docs/live.md).
"""
