"""Calibration: the stereo rig (checkerboard pairs) and the camera-to-robot (hand-eye) transform."""

BOARD_CORNERS = (2, 100)
"""The fewest and most inner corners along a side of a calibration board."""
SQUARE_MM = (0.1, 1000.0)
"""The smallest and largest side of a board square, mm (OpenCV's object points are float32: a
square of 1e-300 mm is 0, and OpenCV fails on the degenerate board)."""
POSES = (3, 1000)
"""The fewest and most poses of a hand-eye collection (3 determine the transform; each pose draws
200 candidates, so 1000 poses are 200,000: seconds, not the memory of the machine)."""
