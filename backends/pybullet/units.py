"""Unit conversions between the backend protocol (SI) and the simulated world (mm, kg, s).

With lengths in mm, a force of 1 N is 1000 kg mm / s^2 and a torque of 1 N m is 1e6 kg mm^2 / s^2.
"""

MM_PER_M = 1000.0
FORCE_PER_N = 1000.0
"""World force units (kg mm / s^2) per newton."""
TORQUE_PER_NM = 1.0e6
"""World torque units (kg mm^2 / s^2) per newton metre."""


def newtons(world_force: float) -> float:
    """World force units -> N."""
    return world_force / FORCE_PER_N
