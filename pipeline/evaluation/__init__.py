"""Evaluation: how well synthesized trajectories match the measured ones (the paper's section 5).

Consumes a corpus and a trained model; produces the evaluation report (FORMATS.md §9: PM, RMSE,
Tables 1–2), its diagnostics, the audio-free baselines, the Figure 9 sweep and the data of the
figures.
"""
