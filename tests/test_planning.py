"""Plans and limits: RCM kinematics, workspace, speed, jaw and path checks, primitive plans."""

import math

import numpy as np
import pytest

from primitives.jaw import Grasp, OpenJaw, Release
from primitives.motion import MoveRelative, MoveTo, PullOut, Penetrate, Retreat
from spm.geometry import Pose, rcm_joints, rcm_joints_many, rcm_position
from spm.models import ArmConfig, WorkspaceLimits
from spm.planning import ArmLimits, ArmState, Move
from spm.primitive import PlanInput


def limits(**ws) -> ArmLimits:
    return ArmLimits("psm1", ArmConfig(workspace=WorkspaceLimits(**ws)))


def test_rcm_forward_inverse_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        yaw, pitch, ins = rng.uniform(-1.5, 1.5), rng.uniform(-0.9, 0.9), rng.uniform(0.01, 0.24)
        p = rcm_position(yaw, pitch, ins)
        assert np.allclose(rcm_joints(p), (yaw, pitch, ins), atol=1e-12)
    pts = rng.uniform(-0.1, 0.1, (50, 3)) + [0, 0, -0.12]
    assert np.allclose(rcm_joints_many(pts), [rcm_joints(p) for p in pts])
    assert rcm_joints(np.array([0, 0, -0.1])) == pytest.approx((0, 0, 0.1))


def test_point_checks_name_the_limit():
    lim = limits(yaw_deg=[-30, 30], pitch_deg=[-20, 20], insertion_mm=[25, 200])
    assert lim.point_violations(np.array([[0, 0, -0.1]])) == []
    (msg,) = lim.point_violations(np.array([[0, 0, -0.21]]))
    assert "insertion 210.0 mm outside [25.0, 200.0] mm" in msg
    (msg,) = lim.point_violations(np.array([[0.1, 0, -0.1]]))
    assert "yaw 45.0 deg" in msg
    (msg,) = lim.point_violations(np.array([[0, 0, -0.01]]))
    assert "insertion 10.0 mm" in msg


def test_path_check_catches_a_segment_through_the_cannula():
    """Both ends are in the workspace, but the straight line passes within 25 mm of the RCM."""
    lim = limits(insertion_mm=[25, 200])
    a, b = np.array([0.08, 0, -0.015]), np.array([-0.08, 0, -0.015])
    assert lim.point_violations(np.vstack([a, b])) == []
    assert lim.path_violations(a, b)


def test_box_limits():
    lim = limits(box_min_mm=[-20, -20, -150], box_max_mm=[20, 20, -30])
    assert lim.point_violations(np.array([[0, 0, -0.1]])) == []
    assert "outside the workspace box" in lim.point_violations(np.array([[0.03, 0, -0.1]]))[0]


def test_speed_jaw_and_wrist_limits():
    lim = ArmLimits("psm1", ArmConfig())
    state = ArmState(Pose.from_position([0, 0, -0.1]), 0.0)
    assert "exceeds the limit 50.0 mm/s" in lim.step_violations(Move(Pose.from_position([0, 0, -0.11]), 0.06), state)[0]
    assert lim.jaw_violations(math.radians(90), 1.0)[0].startswith("jaw angle 90.0 deg")
    bent = Pose.from_position([0, 0, -0.1], tool_axis=np.array([1.0, 0, 0]))
    assert "wrist limit" in lim.orientation_violations(bent)[0]
    slow = Move(Pose.from_position([0, 0, -0.2]), 0.001)  # 100 mm at 1 mm/s = 100 s > 30 s timeout
    assert any("longer than move_timeout_s" in v for v in lim.step_violations(slow, state))


def test_primitive_plans_follow_the_tool_axis():
    lim = ArmLimits("psm1", ArmConfig())
    start = ArmState(Pose.from_position([0.03, 0.0, -0.1]), 0.0)
    given = PlanInput(start, lim, "s")
    axis = start.pose.tool_axis
    deeper = Penetrate().plan(Penetrate.Params(depth_mm=3), given).end.pose.position
    assert np.allclose(deeper - start.pose.position, axis * 0.003)
    back = PullOut().plan(PullOut.Params(distance_mm=6), given).end.pose.position
    assert np.allclose(back - start.pose.position, -axis * 0.006)
    rel = MoveRelative().plan(MoveRelative.Params(offset_mm=[0, 0, 5], frame="tool"), given).end.pose.position
    assert np.allclose(rel, deeper + axis * 0.002)
    to = MoveTo().plan(MoveTo.Params(position_mm=[0, 0, -120]), given)
    assert np.allclose(to.end.pose.position, [0, 0, -0.12]) and np.allclose(to.end.pose.tool_axis, [0, 0, -1])
    home = Retreat().plan(Retreat.Params(withdraw_mm=10), given)
    assert len(home.steps) == 2 and np.allclose(home.end.pose.position, [0, 0, -0.06])


def test_grasp_and_release_track_holding():
    lim = ArmLimits("psm2", ArmConfig())
    given = PlanInput(ArmState(Pose.from_position([0, 0, -0.1]), 0.5), lim, "retract")
    held = Grasp().plan(Grasp.Params(), given).end
    assert held.holding == "retract" and held.jaw_rad == 0.0
    opened = OpenJaw().plan(OpenJaw.Params(angle_deg=40), PlanInput(held, lim, "x")).end
    assert opened.holding == "retract"  # opening is not a release unless it says so
    released = Release().plan(Release.Params(), PlanInput(held, lim, "x")).end
    assert released.holding is None


def test_plan_check_reports_the_step_index():
    lim = limits(insertion_mm=[25, 200])
    start = ArmState(Pose.from_position([0, 0, -0.1]), 0.0)
    plan = Penetrate().plan(Penetrate.Params(depth_mm=150, speed_mm_s=10), PlanInput(start, lim, "s"))
    problems, _ = lim.check_plan(plan, start)
    assert problems and problems[0][0] == 0 and "insertion" in problems[0][1]
