"""The demo lab: realistic recordings of a speaker with markers, with known ground truth."""
