"""The PyBullet backend: two PSM-like arms with a remote centre of motion, a stereo camera rendered by
PyBullet's TinyRenderer, and a phantom whose connective layer is an array of breakable constraints.

World frame = the LEFT camera frame (OpenCV axes: x right, y down, z forward), in millimetres:
PyBullet's contact and constraint solver is tuned for bodies of centimetres to metres in their own
units, and the phantom's connective elements are about 1 mm, so lengths are simulated in mm
(:mod:`spm_builtins.backends.pybullet.units` converts at the protocol boundary, which stays SI).
"""
