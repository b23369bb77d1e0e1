"""The PyBullet PSM-like arm against its own physics: the URDF's chain keeps the RCM, the
closed-form IK reproduces PyBullet's forward kinematics, and moves track under joint control."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pybullet_support import enabled, make_backend  # skips without PyBullet

from spm.backend import ArmFault
from spm.geometry import Pose
from spm_builtins.backends.psm_kinematics import JOINTS, LIMITS


@pytest.fixture(scope="module")
def backend():
    be = enabled(make_backend())
    yield be
    be.stop()


def _set_joints(body, q):
    c = body.world.client
    for j, v in zip(body.arm_joints, q):
        c.resetJointState(body.id, j, float(v) * (1000.0 if j == body.arm_joints[2] else 1.0))


def _random_joints(rng, n):
    lo = np.array([LIMITS[j][0] for j in JOINTS])
    hi = np.array([LIMITS[j][1] for j in JOINTS])
    q = rng.uniform(lo, hi, size=(n, 6))
    q[:, 2] = rng.uniform(0.03, 0.24, n)  # beyond the cannula
    return q


def _pybullet_tip(body) -> tuple[np.ndarray, np.ndarray]:
    """The tool tip (world mm) and its rotation, from PyBullet's own link state."""
    c = body.world.client
    state = c.getLinkState(body.id, body.tip_link, computeForwardKinematics=True)
    rot = np.array(c.getMatrixFromQuaternion(state[5])).reshape(3, 3)
    return np.asarray(state[4]) + rot[:, 2] * body.psm.tip_length_m * 1000.0, rot


def test_the_shaft_passes_the_rcm_for_every_joint_value(backend):
    body = backend.arms["psm1"].body
    c = body.world.client
    worst = 0.0
    for q in _random_joints(np.random.default_rng(0), 300):
        _set_joints(body, q)
        state = c.getLinkState(body.id, body.arm_joints[2], computeForwardKinematics=True)  # the shaft link
        origin = np.asarray(state[4])
        axis = np.array(c.getMatrixFromQuaternion(state[5])).reshape(3, 3)[:, 2]
        rcm = body.base_position_mm
        worst = max(worst, float(np.linalg.norm(np.cross(rcm - origin, axis))))
    assert worst < 0.1, f"the shaft missed the RCM by {worst:.4f} mm"


def test_closed_form_ik_reproduces_pybullets_forward_kinematics(backend):
    body = backend.arms["psm1"].body
    worst_mm, worst_rad = 0.0, 0.0
    for q in _random_joints(np.random.default_rng(1), 300):
        pose = Pose(*body.psm.forward(q)[:2])
        solved = body.inverse(pose, roll_hint=float(q[3]))
        _set_joints(body, solved)
        tip_mm, rot = _pybullet_tip(body)
        goal_mm = body.base_to_world(pose.position * 1000.0)
        worst_mm = max(worst_mm, float(np.linalg.norm(tip_mm - goal_mm)))
        r = (body.base_rotation @ pose.rotation).T @ rot
        worst_rad = max(worst_rad, float(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))
    assert worst_mm < 1e-3, f"IK vs PyBullet FK: {worst_mm * 1000:.3f} um"
    assert worst_rad < 1e-6


def test_an_unreachable_goal_is_refused_naming_the_joint(backend):
    arm = backend.arms["psm1"]
    before = arm.measured_cp().pose.position.copy()
    with pytest.raises(ArmFault, match="insertion"):
        arm.move_cp(Pose.from_position(np.array([0.0, 0.0, -0.30])), 0.01)
    with pytest.raises(ArmFault, match="pitch"):
        arm.move_cp(Pose.from_position(np.array([0.0, -0.15, -0.05])), 0.01)
    assert np.allclose(arm.measured_cp().pose.position, before, atol=1e-6)


def test_a_move_tracks_its_line_and_ends_within_half_a_millimetre():
    be = enabled(make_backend())
    try:
        arm = be.arms["psm1"]
        start = arm.measured_cp().pose
        goal = Pose.from_position(np.array([0.012, 0.008, -0.105]))
        lag = []

        def sample():
            lag.append(arm.body.tip_pose().distance_to(Pose(arm.body.psm.forward(arm.body.targets)[0], np.eye(3))))

        be.world.on_step(sample)
        arm.move_cp(goal, 0.02).wait(20.0)
        final_mm = arm.measured_cp().pose.distance_to(goal) * 1000
        assert final_mm < 0.5
        assert max(lag) * 1000 > 1e-3, "the tip followed its targets exactly: no dynamics"
        assert start.distance_to(goal) > 0.06
    finally:
        be.stop()


def test_the_jaws_open_and_close(backend):
    jaw = backend.arms["psm1"].jaw
    jaw.move_jp(math.radians(50), math.radians(90)).wait(5.0)
    assert jaw.measured_js().position[0] == pytest.approx(math.radians(50), abs=math.radians(1))
    jaw.move_jp(0.0, math.radians(90)).wait(5.0)
    assert jaw.measured_js().position[0] == pytest.approx(0.0, abs=math.radians(1))
    with pytest.raises(ArmFault, match="jaw goal"):
        jaw.move_jp(2.0, 1.0)


def test_a_turn_of_the_wrist_lasts_angle_over_angular_speed(backend):
    """A move that only rolls the tool (same tip position) is interpolated at the angular speed,
    not jumped: 90 deg at 45 deg/s takes 2 s of simulated time and ends on the goal's orientation."""
    arm = backend.arms["psm1"]
    start = arm.measured_cp().pose
    roll = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about the tool axis
    goal = Pose(start.position.copy(), start.rotation @ roll)
    t0 = backend.world.now()
    arm.move_cp(goal, 0.01, math.radians(45)).wait(10.0)
    assert backend.world.now() - t0 == pytest.approx(2.0, abs=0.35)
    assert arm.measured_cp().pose.angle_to(goal) < math.radians(0.5)
    assert arm.measured_cp().pose.distance_to(goal) < 2e-4
