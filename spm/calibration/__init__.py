"""Calibration: the stereo rig (checkerboard pairs) and the camera-to-robot (hand-eye) transform."""
