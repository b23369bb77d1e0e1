"""Plans and limits: RCM kinematics, workspace, speed, jaw and path checks, primitive plans."""

import copy
import dataclasses
import math
import pickle
import warnings

import numpy as np
import pytest

from spm.diagnostics import Loc, Mark
from spm.geometry import Pose, rcm_joints, rcm_joints_many, rcm_position
from spm.model.workflow import ArmConfig, WorkspaceLimits
from spm.plan.motion import ArmLimits, ArmState, Dwell, JawMove, MotionPlan, Move, PlanBatch
from spm.primitive import PlanInput
from spm.subtask import PrimitiveCall
from spm_builtins.primitives.jaw import Grasp, OpenJaw, Release
from spm_builtins.primitives.motion import MoveRelative, MoveTo, Penetrate, PullOut, Retreat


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


def test_a_batch_reports_what_each_step_checked_alone_reports():
    """PlanBatch filters the steps with vectorised checks first: it must miss nothing, near every
    limit, with NaNs and with a jawless arm, and keep the order (plan, step, path first)."""
    from spm.model.workflow import JawConfig, SpeedLimits
    from spm.plan.motion import Dwell, JawMove, MotionPlan, PlanBatch

    rng = np.random.default_rng(7)
    wrist = math.radians(30)  # the workspace's wrist_deg below
    for jaw in (JawConfig(), None):
        config = ArmConfig(workspace=WorkspaceLimits(yaw_deg=[-40, 40], pitch_deg=[-30, 30], insertion_mm=[25, 150], wrist_deg=30),
                           speed_limits=SpeedLimits(linear_mm_s=20, jaw_deg_s=60), jaw=jaw, move_timeout_s=30)
        lim = ArmLimits("psm1", config)

        def random_step(start):
            kind = rng.integers(3)
            if kind == 0:
                position = rng.uniform([-0.08, -0.08, -0.17], [0.08, 0.08, -0.01])
                axis = position / np.linalg.norm(position)
                if rng.random() < 0.5:  # tilt the tool axis near the wrist limit
                    tilt = wrist + rng.choice([-1e-7, -2e-9, 2e-9, 1e-7, 0.3, -0.3])
                    ortho = np.cross(axis, [1.0, 0, 0])
                    ortho /= np.linalg.norm(ortho)
                    axis = np.cos(tilt) * axis + np.sin(tilt) * ortho
                speed = rng.choice([0.02, 0.02 + 1e-13, 0.02 + 1e-11, 0.01, 0.001, 0.0, -0.01, float("nan")])
                if rng.random() < 0.3:  # a move that takes about move_timeout_s
                    speed = np.linalg.norm(position - start.pose.position) / 30 * rng.choice([1 - 1e-10, 1 + 1e-10])
                return Move(Pose.from_position(position, axis), speed)
            if kind == 1:
                angle = rng.choice([math.radians(80) + 1e-10, math.radians(80) + 2e-9, 0.5, -0.8, float("nan")])
                return JawMove(angle, rng.choice([math.radians(60), math.radians(60) + 1e-11, 1.0, 0.0]))
            return Dwell(rng.choice([1.0, 0.0, -1.0]))

        batch = PlanBatch(lim)
        expected = []
        plain = []
        for order in range(40):
            state = ArmState(Pose.from_position(rng.uniform([-0.05, -0.05, -0.15], [0.05, 0.05, -0.05])), 0.0)
            steps = []
            for _ in range(rng.integers(1, 5)):
                steps.append(random_step(ArmState(steps[-1].target, 0.0) if steps and isinstance(steps[-1], Move) else state))
            plan = MotionPlan(steps)
            batch.add(plan, state, order)
            plain += [(order, i, msg) for i, msg in lim.check_plan(plan, state)[0]]
            for i, step in enumerate(plan.steps):
                if isinstance(step, Move):
                    expected += [(order, i, msg) for msg in lim.path_violations(state.pose.position, step.target.position)]
                expected += [(order, i, msg) for msg in lim._scalar_violations(step, state)]
                state = ArmState(step.target, state.jaw_rad) if isinstance(step, Move) else state
        assert batch.problems() == expected == plain
        assert len(expected) > 40


def _reference_bad(lim: ArmLimits, pts: np.ndarray) -> np.ndarray:
    """The workspace mask computed the plain way: every point's joints, then the limits."""
    j = rcm_joints_many(pts)
    eps = 1e-9
    bad = (j[:, 0] < lim.yaw[0] - eps) | (j[:, 0] > lim.yaw[1] + eps) | (j[:, 1] < lim.pitch[0] - eps)
    bad |= (j[:, 1] > lim.pitch[1] + eps) | (j[:, 2] < lim.insertion[0] - eps) | (j[:, 2] > lim.insertion[1] + eps)
    if lim.box is not None:
        bad |= np.any(pts < lim.box[0] - eps, axis=1) | np.any(pts > lim.box[1] + eps, axis=1)
    return bad | ~np.isfinite(pts).all(axis=1)


@pytest.mark.parametrize(
    "ws",
    [
        {},  # the defaults: yaw beyond +-90 deg
        {"yaw_deg": [-60, 60], "pitch_deg": [-45, 45], "insertion_mm": [25, 200]},
        {"yaw_deg": [10, 30], "pitch_deg": [-90, -20], "insertion_mm": [0, 240]},
        {"yaw_deg": [-179, 179], "pitch_deg": [-95, 95], "box_min_mm": [-40, -40, -150], "box_max_mm": [40, 40, -20]},
        {"yaw_deg": [95, 120], "pitch_deg": [80, 100]},
        {"pitch_deg": [91, 100]},  # limits no point in front of the RCM can meet
        {"pitch_deg": [-100, -91]},
        {"yaw_deg": [91, 120]},
        {"yaw_deg": [-120, -91]},
    ],
)
def test_the_workspace_mask_skips_no_point(ws):
    """The angles are computed only where sines and tangents cannot clear a point: the mask must be
    the plain one exactly, near every limit, behind the RCM, at the RCM and with NaNs."""
    lim = limits(**ws)
    rng = np.random.default_rng(3)
    pts = [rng.uniform(-0.25, 0.25, (20000, 3)), np.zeros((1, 3)), np.array([[np.nan, 0, -0.1], [0, 0, 0.1], [0, 0.1, 0]])]
    steep = (math.pi / 2 - 1e-3, math.pi / 2 - 1e-7, -math.pi / 2 + 1e-3, -math.pi / 2 + 1e-7)
    for yaw in (*lim.yaw, 0.0, math.pi / 2, -math.pi / 2, *steep):  # on and around each angle limit
        for pitch in (*lim.pitch, 0.0, *steep):
            for delta in (-2e-9, -1e-9, -1e-12, 0.0, 1e-12, 1e-9, 2e-9):
                for ins in (0.01, 0.1, 0.2):
                    pts.append(rcm_position(yaw + delta, pitch, ins)[None, :])
                    pts.append(rcm_position(yaw, pitch + delta, ins)[None, :])
    pts = np.vstack(pts)
    assert np.array_equal(lim._bad(pts), _reference_bad(lim, pts))
    assert np.array_equal(lim._bad_xyz_batch(pts[:, 0], pts[:, 1], pts[:, 2]), lim._bad(pts))
    starts, ends = pts[:-1:2][:800], pts[1::2][:800]
    found = lim.segments_violations(starts, ends)
    lengths = np.linalg.norm(ends - starts, axis=1)
    for k in range(len(starts)):  # and each sampled segment reports the same first bad sample
        n = max(2, int(np.ceil(lengths[k] / lim.PATH_SAMPLE_M)) + 1)
        samples = starts[k] + (ends[k] - starts[k]) * (np.arange(n) / (n - 1))[:, None]
        bad = _reference_bad(lim, samples)
        assert found.get(k) == (lim._explain(samples[int(np.argmax(bad))]) if bad.any() else None)
        assert lim.path_violations(starts[k], ends[k]) == ([found[k]] if k in found else [])


def test_a_move_that_mostly_turns_the_wrist_is_timed_by_its_rotation():
    """The static check times a move as the backends run it: the longer of distance at speed and
    rotation at the angular speed limit; a 90 deg turn at 2 deg/s (45 s) outlasts move_timeout_s."""
    from spm.model.workflow import SpeedLimits
    from spm.plan.motion import MotionPlan, PlanBatch

    lim = ArmLimits("psm1", ArmConfig(speed_limits=SpeedLimits(angular_deg_s=2.0), move_timeout_s=30))
    start = ArmState(Pose.from_position([0.0, 0.0, -0.1]), 0.0)
    turned = Pose(start.pose.position, start.pose.rotation @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]))
    step = Move(turned, 0.01)
    problems = lim._scalar_violations(step, start)
    assert problems and "45.0 s" in problems[0] and "2 deg/s" in problems[0]
    batch = PlanBatch(lim)
    batch.add(MotionPlan([step]), start, 0)
    assert [msg for *_, msg in batch.problems()] == problems
    assert ArmLimits("psm1", ArmConfig(move_timeout_s=30))._scalar_violations(step, start) == []  # 2 s at 45 deg/s


@pytest.mark.parametrize(
    "ws",
    [
        {},
        {"yaw_deg": [-60, 60], "pitch_deg": [-45, 45], "insertion_mm": [25, 200]},
        {"yaw_deg": [10, 30], "pitch_deg": [-90, -20], "insertion_mm": [0, 240]},
        {"yaw_deg": [-179, 179], "pitch_deg": [-95, 95], "box_min_mm": [-40, -40, -150], "box_max_mm": [40, 40, -20]},
        {"yaw_deg": [-170, 170], "pitch_deg": [-30, 60], "insertion_mm": [80, 120]},
    ],
)
def test_segments_skipped_unsampled_are_those_no_sample_of_which_is_outside(ws):
    """segments_violations samples only the segments it cannot clear from their ends: it must
    report exactly what sampling every segment reports, for segments whose ends are inside the
    workspace but whose middles may leave it (through the inner insertion limit, bulging past a
    pitch limit, sweeping the long way round in yaw, leaving the box)."""
    lim = limits(**ws)
    rng = np.random.default_rng(11)
    n = 3000

    def inside(count):
        yaw = rng.uniform(*lim.yaw, count)
        pitch = rng.uniform(*lim.pitch, count)
        ins = rng.uniform(max(lim.insertion[0], 1e-3), lim.insertion[1], count)
        pts = np.array([rcm_position(*j) for j in zip(yaw, pitch, ins)])
        return pts if lim.box is None else np.clip(pts, lim.box[0] + 0.001, lim.box[1] - 0.001)

    starts = inside(n)
    ends = np.vstack([inside(n // 2), starts[: n - n // 2] + rng.normal(0, 0.01, (n - n // 2, 3))])  # long and short
    found = lim.segments_violations(starts, ends)
    assert found == lim.segments_violations_sampled(starts, ends)
    skipped = int(lim._segments_surely_inside(starts, ends).sum())
    assert skipped > n // 10 and len(found) > 0  # both paths really ran


def test_a_position_that_is_not_finite_is_outside_the_workspace():
    """NaN passes every comparison with a limit: a NaN or inf point or path end must still be
    refused, with a message that says why (perception could produce one at run time)."""
    lim = limits()
    for bad in ([np.nan, 0.0, -0.1], [0.0, np.inf, -0.1], [0.0, 0.0, -np.inf]):
        assert lim.point_violations(np.array([bad])) == [lim._explain(np.array(bad))]
        assert "not a finite position" in lim._explain(np.array(bad))
        inside = np.array([0.0, 0.0, -0.1])
        for a, b in ((inside, np.array(bad)), (np.array(bad), inside)):
            found = lim.segments_violations(np.array([inside, a]), np.array([inside + 0.001, b]))
            assert list(found) == [1] and "not a finite position" in found[1]


def test_the_run_time_guard_checks_the_plain_way(monkeypatch):
    """step_violations, which the guarded arm asks before every command, samples the path and
    converts every sample to joints: the batch filters (which clear points and segments from
    bounds) are not on its way, and it finds what they find."""
    lim = limits(yaw_deg=[-30, 30], pitch_deg=[-20, 20], insertion_mm=[25, 200])
    start = ArmState(Pose.from_position([0.0, 0.0, -0.1]), 0.0)
    through_cannula = Move(Pose.from_position([0.08, 0.0, -0.015]), 0.01)
    inside = Move(Pose.from_position([0.01, 0.01, -0.12]), 0.01)
    expected = [lim.step_violations(step, start) for step in (through_cannula, inside)]

    def refuse(*args):
        raise AssertionError("a batch filter on the run-time guard's way")

    for name in ("_segments_surely_inside", "_angles_surely_inside", "_bad_xyz_batch", "segments_violations"):
        monkeypatch.setattr(lim, name, refuse)
    assert [lim.step_violations(step, start) for step in (through_cannula, inside)] == expected
    assert expected[1] == [] and any("insertion" in v or "outside" in v for v in expected[0])


@pytest.mark.parametrize("target_m", [[0.045, -0.015, -1e305], [1e300, 1e300, 1e300], [0.0, 0.0, -20.0]])
def test_a_path_to_a_point_far_away_is_refused_at_once(target_m):
    """A target written as -1e308 mm is finite, but its path cannot be sampled every millimetre:
    it is refused at its end, the same way one step at a time and in a batch, without a warning."""
    lim = limits()
    start = ArmState(Pose.from_position([0.0, 0.0, -0.1]), 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        step = Move(Pose.from_position(np.array(target_m)), 0.01)
        plain = lim.step_violations(step, start)
        batch = PlanBatch(lim)
        batch.add(MotionPlan([step]), start, "t")
        batched = [msg for _tag, _i, msg in batch.problems()]
    workspace = [v for v in plain if v.kind == "workspace"]
    assert len(workspace) == 1 and "outside the workspace" in workspace[0]
    assert sorted(plain) == sorted(batched)
    assert all(len(v) < 300 for v in plain)  # a huge number is written short


def test_the_planning_value_classes():
    """Poses, steps, arm states and primitive calls are frozen values with defaults."""
    pose = Pose(np.zeros(3))
    assert np.array_equal(pose.rotation, np.eye(3))
    assert Move(pose, 0.01).label == "move" and JawMove(0.1, 1.0).label == "jaw" and not JawMove(0.1, 1.0).grasp
    assert Dwell(1.0).label == "hold" and ArmState(pose, 0.2).holding is None
    state = ArmState(pose, 0.2, "s")
    assert dataclasses.replace(state, jaw_rad=0.5) == ArmState(pose, 0.5, "s")
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.jaw_rad = 1.0
    given = PlanInput(state, None, "x")
    assert (given.state, given.limits, given.subtask_id) == (state, None, "x")
    call = PrimitiveCall("n", None, None, ("a",), None)
    assert call.name == "n" and call == PrimitiveCall("n", None, None, ("a",), None)
    assert hash(call) == hash(PrimitiveCall("n", None, None, ("a",), None))  # frozen + eq: hashed by value
    for change in (lambda c: setattr(c, "name", "m"), lambda c: delattr(c, "name"), lambda c: setattr(c, "other", 1)):
        with pytest.raises(dataclasses.FrozenInstanceError):
            change(call)
    marked = PrimitiveCall("n", None, None, ("a", 0), Mark("f.yaml", 3, 4), (("speed", "jaw_speed"),))
    assert copy.copy(marked) == marked and copy.deepcopy(marked) == marked and pickle.loads(pickle.dumps(marked)) == marked
    assert isinstance(marked.loc, Loc) and str(marked.loc) == str(Loc(("a", 0))) and marked.mark == Mark("f.yaml", 3, 4)
