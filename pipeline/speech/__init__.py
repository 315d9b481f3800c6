"""Speech: the acoustic front end and phone timings — LSF and MFCC features, Turkish G2P, HMM
forced alignment and its evaluation, boundary calibration, phone recognition, TextGrid import and
Turkish speech synthesis with phone timings (the paper's sections 3.2–3.3).

Consumes audio (WAV) and Turkish text or tr29 phones; produces features, alignments (TextGrid,
FORMATS.md §5), aligner models and synthetic speech. Imports neither capture nor tracking (an
import contract enforces it).
"""
