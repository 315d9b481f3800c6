"""Capture: camera and microphone sources and the synchronized stereo + audio recorder.

Consumes devices (OpenCV cameras, sounddevice inputs) or a recorded take; produces recording
folders (FORMATS.md §3). See :mod:`pipeline.capture.sources` and :mod:`pipeline.capture.recorder`.
"""
from pipeline.capture.recorder import (AudioClock, Recorder, RecorderStatus, RecordingResult,
                                       VideoPairWriter, record)
from pipeline.capture.sources import (AudioBlock, AudioSource, CameraSource, DeviceList,
                                      OpenCVCamera, SoundDeviceMicrophone, VirtualTake,
                                      describe_devices, list_devices)

__all__ = ["AudioBlock", "AudioClock", "AudioSource", "CameraSource", "DeviceList", "OpenCVCamera",
           "Recorder", "RecorderStatus", "RecordingResult", "SoundDeviceMicrophone",
           "VideoPairWriter", "VirtualTake", "describe_devices", "list_devices", "record"]
