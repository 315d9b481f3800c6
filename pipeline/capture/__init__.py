"""Capture: the stereo rig and the recorder — camera and microphone sources, the synchronized
stereo + audio recorder, and stereo calibration.

Consumes devices (OpenCV cameras, sounddevice inputs), a recorded take or calibration board
views; produces recording folders (FORMATS.md §3) and the rig calibration (FORMATS.md §1).
Imports neither tracking nor speech (an import contract enforces it).
"""
