"""PSM-like kinematics: the shaft passes the RCM, closed-form IK inverts FK, limits are enforced."""

import math

import numpy as np
import pytest

from spm.geometry import rcm_position
from spm_builtins.backends.psm_kinematics import JOINTS, LIMITS, PSM, Unreachable


def random_joints(rng, n):
    lo = np.array([LIMITS[j][0] for j in JOINTS])
    hi = np.array([LIMITS[j][1] for j in JOINTS])
    q = rng.uniform(lo, hi, (n, len(JOINTS)))
    q[:, 2] = rng.uniform(0.03, 0.24, n)  # out of the cannula
    q[:, 4:] = rng.uniform(-1.3, 1.3, (n, 2))  # away from the wrist's gimbal edge
    return q


def test_the_shaft_passes_the_rcm_for_every_joint_value():
    psm = PSM()
    for q in random_joints(np.random.default_rng(0), 500):
        assert psm.shaft_distance_to_rcm(q) < 1e-4  # 0.1 mm; exactly 0 up to rounding


def test_zero_joints_point_down_and_match_the_core_rcm_convention():
    psm = PSM()
    tip, rot, wrist = psm.forward(np.array([0, 0, 0.1, 0, 0, 0]))
    assert np.allclose(wrist, [0, 0, -0.1]) and np.allclose(rot[:, 2], [0, 0, -1])
    assert np.allclose(tip, [0, 0, -0.1 - psm.tip_length_m])
    for yaw, pitch in ((0.3, -0.2), (-1.0, 0.7)):
        _, _, wrist = psm.forward(np.array([yaw, pitch, 0.12, 0, 0, 0]))
        assert np.allclose(wrist, rcm_position(yaw, pitch, 0.12))


def test_inverse_kinematics_reproduces_forward_kinematics_to_a_micrometre():
    psm = PSM()
    worst = 0.0
    for q in random_joints(np.random.default_rng(1), 2000):
        tip, rot, _ = psm.forward(q)
        q2 = psm.inverse(tip, rot, roll_hint=q[3])
        tip2, rot2, _ = psm.forward(q2)
        worst = max(worst, float(np.linalg.norm(tip2 - tip)))
        assert np.allclose(rot2, rot, atol=1e-9)
        assert np.allclose(q2, q, atol=1e-7)
    assert worst < 1e-6


@pytest.mark.parametrize(
    "q, joint",
    [
        ([1.7, 0, 0.1, 0, 0, 0], "yaw"),
        ([0, 1.0, 0.1, 0, 0, 0], "pitch"),
        ([0, 0, 0.25, 0, 0, 0], "insertion"),
        ([0, 0, 0.1, 0, 1.5, 0], "wrist_pitch"),
        ([0, 0, 0.1, 0, 0, -1.45], "wrist_yaw"),
    ],
)
def test_unreachable_poses_are_refused_naming_the_joint(q, joint):
    psm = PSM()
    tip, rot, _ = psm.forward(np.array(q, float))
    with pytest.raises(Unreachable, match=joint):
        psm.inverse(tip, rot)


def test_roll_beyond_pi_uses_the_solution_nearest_the_hint():
    psm = PSM()
    q = np.array([0.2, 0.1, 0.1, 4.0, 0.3, -0.2])
    tip, rot, _ = psm.forward(q)
    assert psm.inverse(tip, rot, roll_hint=4.0)[3] == pytest.approx(4.0)
    assert psm.inverse(tip, rot, roll_hint=-2.0)[3] == pytest.approx(4.0 - 2 * math.pi)
