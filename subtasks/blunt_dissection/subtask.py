"""The ``blunt_dissection`` subtask: the loop of the reference paper, closed through stereo.

capture -> locate -> approach (jaws closed) -> penetrate -> open_jaws -> pull_out -> close_jaws ->
retreat (out of the camera's view) -> capture -> check_exposed -> locate ... -> done; the engine's
safety tail adds ``refused`` (perception cannot support a target: stop safely, never guess),
``fault`` and ``aborted``.

Frames: perception works in the rectified left camera frame (mm, x right, y down, z forward); the
target goes to the arm's base frame through the hand-eye transform p_base = R p_camera + t (from
the backend for simulators, from ``setup.hand_eye`` for a real rig). Before the first motion of
every iteration the whole iteration (approach, contact, penetrate, open, pull out, close, retreat)
is planned from the measured pose and checked against the arm's limits.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from spm.backend import LimitViolation
from spm.perception.colour_map import colourise, display_range
from spm.subtask import PlanContext, Refusal, Requirement, SubtaskAbort, SubtaskPlugin, SubtaskRun
from spm_builtins.subtasks.blunt_dissection.params import BluntDissectionParams, line_problems


class BluntDissectionRun(SubtaskRun):
    def __init__(self, plugin, ctx):
        super().__init__(plugin, ctx)
        self.p: BluntDissectionParams = ctx.params
        self.pipeline = None
        self.hand_eye: tuple[np.ndarray, np.ndarray] | None = None
        self.frame = None
        self.perceived_frame = None
        self.located = None
        self.recent_groups: list[int] = []
        self.depth_history: list[np.ndarray] = []
        """The groove depth profiles (mm) of the status-ok perceptions of the current line, oldest first:
        the exposure decision reads the last of them too (``perception.profile.exposure_history``)."""
        self.calls = []
        self.target: dict | None = None
        self.before_depth: float | None = None
        self.line = None if self.p.line == "operator" else (self.p.line.start_px, self.p.line.end_px)
        """(start_px, end_px) the profile is read along; None until the operator has marked it."""
        self.operator_line = None
        self._setup = None

    # ---------------------------------------------------------------- set-up
    def _prepare(self) -> None:
        from spm_builtins.subtasks.blunt_dissection.pipeline import DissectionPipeline, disparity_range

        ctx, p = self.ctx, self.p
        calib = ctx.camera_calibration(p.camera)
        if calib is None:
            raise Refusal(f"no calibration for camera {p.camera}: set setup.cameras.{p.camera}.calibration")
        arm = ctx.arm
        assert arm is not None  # the subtask requires a jaw, so an arm: validation refuses one without
        self.hand_eye = ctx.hand_eye(arm.name, p.camera)
        if self.hand_eye is None:
            raise Refusal(f"no hand-eye transform between camera {p.camera} and arm {arm.name}: set setup.hand_eye")
        perception = p.perception.model_copy(deep=True)
        if "min_disparity" not in perception.stereo.disparity.model_fields_set:
            rect_f = calib.P1[0][0] if calib.P1 else calib.left.K[0][0]
            lo, num = disparity_range(rect_f, calib.baseline_mm, *p.depth_range_mm)
            perception.stereo.disparity = perception.stereo.disparity.model_copy(update={"min_disparity": lo, "num_disparities": num})
        perception.profile = perception.profile.model_copy(update={"target_depth_mm": p.target_depth_mm, "exposed_fraction": p.exposed_fraction})
        self.pipeline = DissectionPipeline(calib, perception)
        self._setup = (calib, perception)
        if self.line is not None:
            self._record_setup()

    def _record_setup(self) -> None:
        calib, perception = self._setup
        if self.ctx.record_images != "none":  # what spm replay needs besides the pairs: the calibration and the params as run
            self.ctx.record(
                "perception_setup", camera=self.p.camera, calibration=calib.model_dump(mode="json"), perception=perception.model_dump(mode="json"),
                line={"start_px": list(self.line[0]), "end_px": list(self.line[1])},
            )

    def _follow_operator_line(self, previous) -> bool:
        """``line: operator``: ask for the line on the first frame; later, track it into the new
        frame, or ask again if the track is lost. True: the operator must mark it now."""
        from spm_builtins.subtasks.blunt_dissection.operator_line import OperatorLine, track_line

        if self.operator_line is None:
            self.operator_line = OperatorLine(self.ctx, self.p)
        if self.line is None:
            self.operator_line.ask(self.frame)
            return True
        if previous is None:
            return False
        line, problem = track_line(previous.left, self.frame.left, self.line, self.p.track_max_jump_px)
        if problem is not None or line is None:
            self.ctx.record("line_lost", reason=problem, pixels=[list(self.line[0]), list(self.line[1])])
            self.operator_line.ask(self.frame, f"{problem}: mark the line again")
            return True
        self.line = line
        self.ctx.record("line_tracked", pixels=[line[0], line[1]])
        return False

    def _check_retractor(self, moving: bool = False) -> None:
        """No dissection without counter-traction: the retraction must still hold the tissue. Before
        a dissection starts that is a refusal; once the arm is moving, an abort (to the safe state)."""
        arms = self.ctx.arms.values()
        if any(a.sense_grasp() == self.p.retractor for a in arms):
            return
        lost = next((a.lost[1] for a in arms if a.lost is not None and a.lost[0] == self.p.retractor), None)
        why = f"retraction '{self.p.retractor}' is not holding the tissue" + (f": {lost}" if lost else "")
        if moving:
            raise SubtaskAbort(f"{why}: counter-traction lost during the dissection")
        raise Refusal(f"{why}: no dissection without counter-traction")

    # ---------------------------------------------------------------- perception
    def _perceive(self) -> None:
        from spm.report.views import ColourBar, image_view  # here: the report's drawing (OpenCV) is no concern of spm validate

        recent = list(self.recent_groups)
        pair = self.ctx.save_stereo_pair(self.frame, f"iter_{self.ctx.iterations:03d}")
        located = self.pipeline.locate(self.frame.left, self.frame.right, self.line[0], self.line[1], self.recent_groups, earlier_depths_mm=self.depth_history)
        self.located = located
        self.perceived_frame = self.frame
        r = located.result
        doc = r.to_json()
        index = self.ctx.iterations
        overlay = self.ctx.save_image(f"iter_{index:03d}_overlay.jpg", r.draw(located.left_rectified))
        shown_px = display_range(located.disparity)
        disparity = self.ctx.save_image(f"iter_{index:03d}_disparity.jpg", colourise(located.disparity, shown_px))
        line = doc["profile_px"]
        bar = ColourBar("disparity", "px", *shown_px, colormap="jet", invalid="black: no disparity")
        self.ctx.record(
            "perception",
            iteration=index,
            status=r.status,
            reason=r.reason,
            confidence=round(r.confidence, 4),
            exposed=r.exposed,
            exposure_fraction=round(r.exposure_fraction, 4),
            target=None if r.target is None else {
                "px": r.target["px"], "mm": r.target["mm"], "group": r.target["group"],
                **({"uncertain_groups_skipped": r.target["uncertain_groups_skipped"]} if "uncertain_groups_skipped" in r.target else {}),
            },
            profile_px=doc["profile_px"],
            groove_depth_mm=doc["groove_depth_mm"],
            images={"left image: line, profile and target": overlay, "disparity": disparity},
            image_views={"left image: line, profile and target": image_view(around_px=line), "disparity": image_view(around_px=line, colour_bar=bar)},
            series={"groove depth along the profile (mm)": doc["groove_depth_mm"]},
            timings_ms={k: round(v, 2) for k, v in located.timings_ms.items()},
            **({"stereo_pair": pair, "recent_groups": recent} if pair else {}),
        )
        if r.status != "ok":
            raise Refusal(f"perception refused: {r.reason}")
        kept = self.pipeline.params.profile.exposure_history - 1  # what the next perception's exposure reads (perception._fused_depth)
        self.depth_history = [*self.depth_history, np.asarray(r.groove_depth_mm, float)][-kept:] if kept else []

    # ---------------------------------------------------------------- states
    def do_capture(self) -> Literal["first_frame", "new_frame", "needs_line"]:
        if self.pipeline is None:
            self._prepare()
        self._check_retractor()
        previous, self.frame = self.frame, self.ctx.capture(self.p.camera)
        if self.p.line == "operator" and self._follow_operator_line(previous):
            return "needs_line"
        return "new_frame" if self.ctx.iterations else "first_frame"

    def do_await_line(self) -> Literal["waiting", "line_marked", "line_remarked"]:
        """Every arm holds until the operator has marked and confirmed the line on the console."""
        line = self.operator_line.answer()
        if line is None:
            return "waiting"
        first, self.line = self.line is None, line
        self.depth_history = []  # a line marked again: the earlier profiles were read along another one
        if first:
            self._record_setup()
        return "line_remarked" if self.ctx.iterations else "line_marked"

    def do_check_exposed(self) -> Literal["exposed", "not_exposed"]:
        self._perceive()
        self._record_iteration_end()
        if self.located.result.exposed:
            return "exposed"
        if self.ctx.iterations >= self.p.max_iterations:
            raise SubtaskAbort(f"not exposed after {self.ctx.iterations} iterations (max_iterations); exposure {self.located.result.exposure_fraction:.0%}")
        return "not_exposed"

    def do_locate(self) -> Literal["exposed", "target_found"]:
        if self.perceived_frame is not self.frame:  # the first frame: check_exposed did not see it
            self._perceive()
            if self.located.result.exposed:
                return "exposed"
        r = self.located.result
        target = r.target
        cam = np.asarray(target["mm"], float)
        arm, hand_eye = self.ctx.arm, self.hand_eye
        assert arm is not None and hand_eye is not None  # both checked when the subtask began (a Refusal without)
        R, t = hand_eye
        base_mm = R @ cam + t
        approach_cam = np.asarray(target["approach"], float)
        axis = R @ approach_cam
        shaft = base_mm / np.linalg.norm(base_mm)
        if math.degrees(math.acos(float(np.clip(np.dot(axis, shaft), -1, 1)))) > math.degrees(arm.limits.wrist) * 0.9:
            axis = shaft  # the wrist cannot align with the surface normal: go in along the shaft
        axis = axis / np.linalg.norm(axis)
        approach = base_mm - axis * self.p.approach_offset_mm
        jaws = _line_direction(r.profile_mm)
        jaws = None if jaws is None else (R @ jaws).tolist()  # the jaws open along the line, spreading the layers along it
        ctx, p = self.ctx.plan_ctx, self.p
        self.calls = [
            ctx.call("close_jaw", "close_jaw"),
            ctx.call("move_to", "approach", position_mm=approach.tolist(), speed_mm_s=p.speed_mm_s, tool_axis=axis.tolist(), jaw_direction=jaws),
            ctx.call("move_to", "contact", position_mm=base_mm.tolist(), speed_mm_s=p.contact_speed_mm_s, tool_axis=axis.tolist(), jaw_direction=jaws),
            ctx.call("penetrate", "penetrate", depth_mm=p.penetration_depth_mm, speed_mm_s=p.penetration_speed_mm_s),
            ctx.call("open_jaw", "open_jaw", angle_deg=p.jaw_open_deg),
            ctx.call("pull_out", "pull_out", distance_mm=p.pull_out_mm, speed_mm_s=p.pull_out_speed_mm_s),
            ctx.call("close_jaw", "close_jaw"),
            ctx.call("retreat", "retreat", speed_mm_s=p.speed_mm_s),
        ]
        try:
            self.ctx.check_plan_from_measured(self.calls)
        except LimitViolation as exc:
            raise LimitViolation(f"target {np.round(base_mm, 1).tolist()} mm (arm base) rejected before motion: {exc}") from None
        depth = r.groove_depth_mm[target["index"]]
        self.before_depth = None if not np.isfinite(depth) else float(depth)
        self.target = {
            "px": target["px"], "camera_mm": target["mm"], "base_mm": base_mm.round(3).tolist(), "tool_axis": axis.round(5).tolist(),
            "jaw_direction": None if jaws is None else np.round(jaws, 5).tolist(), "group": target["group"], "index": target["index"],
        }
        self.recent_groups.append(int(target["group"]))
        self.ctx.record("target", iteration=self.ctx.iterations, **self.target, groove_depth_before_mm=self.before_depth)
        return "target_found"

    def _moving(self, index: int) -> None:
        """Execute the ``index``-th planned call with the retractor's grasp checked before and
        after each of its steps: counter-traction lost mid-motion aborts to the safe state."""
        self.ctx.execute(self.calls[index], guard=lambda: self._check_retractor(moving=True))

    def do_approach(self) -> Literal["at_tissue"]:
        for index in (0, 1, 2):
            self._moving(index)
        return "at_tissue"

    def do_penetrate(self) -> Literal["penetrated"]:
        self._moving(3)
        return "penetrated"

    def do_open_jaws(self) -> Literal["opened"]:
        self._moving(4)
        return "opened"

    def do_pull_out(self) -> Literal["pulled_out"]:
        self._moving(5)
        return "pulled_out"

    def do_close_jaws(self) -> Literal["closed"]:
        self.ctx.execute(self.calls[6])
        return "closed"

    def do_retreat(self) -> Literal["retreated"]:
        self.ctx.execute(self.calls[7])
        self.ctx.iterations += 1
        return "retreated"

    def _record_iteration_end(self) -> None:
        if self.target is None:
            return
        r = self.located.result
        after = r.groove_depth_mm[self.target["index"]] if r.status == "ok" and self.target["index"] < len(r.groove_depth_mm) else float("nan")
        self.ctx.record(
            "iteration",
            iteration=self.ctx.iterations - 1,
            target=self.target,
            groove_depth_before_mm=self.before_depth,
            groove_depth_after_mm=None if not np.isfinite(after) else round(float(after), 4),
            exposure_fraction=round(r.exposure_fraction, 4),
        )


def _line_direction(profile_mm: np.ndarray) -> np.ndarray | None:
    """Unit direction (camera frame) of the dissection line: the principal axis of the profile's
    valid 3-D points, oriented from start to end; None if fewer than two are valid."""
    pts = np.asarray(profile_mm, float)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 2:
        return None
    centred = pts - pts.mean(axis=0)
    direction = np.linalg.svd(centred, full_matrices=False)[2][0]
    return direction if np.dot(direction, pts[-1] - pts[0]) >= 0 else -direction


class BluntDissection(SubtaskPlugin):
    """Blunt dissection of the reference paper (Elek, Nagy et al. 2017), in closed loop through stereo.

    While the retractor holds the top layer, the dissector goes to the shallowest part of the
    dissection profile, pushes in, opens its jaws, pulls out, closes, leaves the camera's view, and
    a new stereo image decides whether the target structure is exposed (the groove is at least
    ``target_depth_mm`` deep along ``exposed_fraction`` of the profile). Perception that cannot
    support a target ends the subtask as ``refused`` with the arm retreated; nothing is guessed.
    """

    name = "blunt_dissection"
    summary = "the paper's blunt-dissection loop: locate the shallowest groove point, push, open, pull out, repeat until exposed"
    Params = BluntDissectionParams
    states = ["capture", "await_line", "locate", "approach", "penetrate", "open_jaws", "pull_out", "close_jaws", "retreat", "check_exposed"]
    transitions = [
        {"trigger": "first_frame", "source": "capture", "dest": "locate"},
        {"trigger": "new_frame", "source": "capture", "dest": "check_exposed"},
        {"trigger": "needs_line", "source": "capture", "dest": "await_line"},
        {"trigger": "waiting", "source": "await_line", "dest": "await_line"},
        {"trigger": "line_marked", "source": "await_line", "dest": "locate"},
        {"trigger": "line_remarked", "source": "await_line", "dest": "check_exposed"},
        {"trigger": "exposed", "source": ["locate", "check_exposed"], "dest": "done"},
        {"trigger": "not_exposed", "source": "check_exposed", "dest": "locate"},
        {"trigger": "target_found", "source": "locate", "dest": "approach"},
        {"trigger": "at_tissue", "source": "approach", "dest": "penetrate"},
        {"trigger": "penetrated", "source": "penetrate", "dest": "open_jaws"},
        {"trigger": "opened", "source": "open_jaws", "dest": "pull_out"},
        {"trigger": "pulled_out", "source": "pull_out", "dest": "close_jaws"},
        {"trigger": "closed", "source": "close_jaws", "dest": "retreat"},
        {"trigger": "retreated", "source": "retreat", "dest": "capture"},
    ]
    initial = "capture"
    run_class = BluntDissectionRun

    def replay(self, run_dir, events: list[dict], subtask: str, overrides: dict | None = None) -> list[dict]:
        """``spm replay``: each recorded perception decision of ``subtask`` against the same one
        re-run on its kept stereo pair, with the recorded perception params or ``overrides`` of
        them (see :mod:`spm_builtins.subtasks.blunt_dissection.replay`)."""
        from spm_builtins.subtasks.blunt_dissection.replay import replay_decisions

        return replay_decisions(run_dir, events, subtask, overrides)

    def requirements(self, ctx: PlanContext) -> list[Requirement]:
        p: BluntDissectionParams = ctx.params
        return [Requirement("camera", p.camera, "camera"), Requirement("jaw"), Requirement("holding", p.retractor, "retractor")]

    def check(self, ctx: PlanContext, setup) -> list[tuple[str, str]]:
        """Static checks of the params against the setup: ``[(param field, message)]``."""
        p: BluntDissectionParams = ctx.params
        out = []
        cam = setup.cameras.get(p.camera)
        if cam is not None:
            out += line_problems(p, p.camera, cam)
        if ctx.limits is not None:
            lim = ctx.limits
            for field, speed in (
                ("speed_mm_s", p.speed_mm_s), ("contact_speed_mm_s", p.contact_speed_mm_s), ("penetration_speed_mm_s", p.penetration_speed_mm_s),
                ("pull_out_speed_mm_s", p.pull_out_speed_mm_s),
            ):
                out += [(field, v) for v in lim.speed_violations(speed / 1000.0)]
            if p.approach_offset_mm / 1000.0 > 2 * lim.insertion[1]:  # two points of the workspace are at most this far apart
                out.append(("approach_offset_mm", f"approach_offset_mm {p.approach_offset_mm:g} is more than the workspace of {ctx.arm} is wide "
                                                  f"(2 x {lim.insertion[1] * 1000:g} mm of insertion): every approach pose would be outside it"))
            if lim.jaw is not None and math.radians(p.jaw_open_deg) > lim.jaw[1] + 1e-9:
                out.append(("jaw_open_deg", f"jaw_open_deg {p.jaw_open_deg:g} exceeds the jaw limit {math.degrees(lim.jaw[1]):.1f} deg of {ctx.arm}"))
        return out
