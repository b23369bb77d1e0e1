"""The physical phantom: fibres break only where the dissector's opened jaws push the connective
layer, nothing breaks when the jaws open in the air, and the retractor holds the top layer under a
constant pull (or loses it when its grip is weaker than the tissue's pull)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pybullet_support import enabled, make_backend, to_base  # skips without PyBullet

from spm.geometry import Pose

S_MM = 20.0
"""Where along the line (from its start) the test dissects."""


def _dissect(be, s_mm: float):
    """Approach the groove at arc position ``s_mm`` (its current bottom), push 3 mm, open 50 deg
    along the line, pull out 6 mm, close: the paper's motion."""
    arm = be.arms["psm1"]
    g = be.tissue.geometry
    depth = float(be.tissue.depth_at(s_mm))
    target = to_base(be, "psm1", g.to_world(np.array([s_mm, 0.0, depth])))
    axis = to_base(be, "psm1", g.to_world(np.array([s_mm, 0.0, depth + 1.0]))) - target
    along = to_base(be, "psm1", g.to_world(np.array([s_mm + 1.0, 0.0, depth]))) - target
    axis /= np.linalg.norm(axis)
    approach = Pose.from_position(target - axis * 0.02, axis, along)
    contact = Pose.from_position(target, axis, along)
    arm.move_cp(approach, 0.02).wait(20)
    arm.move_cp(contact, 0.005).wait(20)
    arm.move_cp(contact.translated(axis * 0.003), 0.002).wait(20)
    arm.jaw.move_jp(math.radians(50), math.radians(90)).wait(5)
    arm.move_cp(contact.translated(-axis * 0.003), 0.005).wait(20)
    arm.jaw.move_jp(0.0, math.radians(90)).wait(5)
    arm.move_cp(approach, 0.02).wait(20)


@pytest.fixture
def backend():
    be = enabled(make_backend())
    yield be
    be.stop()


def test_fibres_break_only_where_the_jaws_opened(backend):
    tissue = backend.tissue
    before = tissue.top_depth_mm().copy()
    _dissect(backend, S_MM)
    assert tissue.breaks, "pushing in and opening the jaws broke nothing"
    broken_s = np.array([b["s_mm"] for b in tissue.breaks])
    span = 2 * 9.1 * math.sin(math.radians(25))  # the jaw tips' separation along the line
    assert np.all(np.abs(broken_s - S_MM) <= span / 2 + 2.0), f"fibres broke at s = {sorted(set(broken_s))}, far from {S_MM} mm"
    after = tissue.top_depth_mm()
    deeper = np.flatnonzero(after > before)
    assert np.all(np.abs(tissue.geometry.s_centres[deeper] - S_MM) <= span / 2 + 2.0)
    assert after.max() >= before.max() + 2.0, "the groove did not deepen by the push"
    assert {b["arm"] for b in tissue.breaks} == {"psm1"}
    assert not tissue.live, "elements stayed live after the tool left"


def test_opening_the_jaws_just_above_the_tissue_breaks_nothing(backend):
    """The tip hovers 0.5 mm above the connective layer's top (close enough for its elements to be
    simulated, live) while the jaws open: no contact, no fibre breaks."""
    tissue, arm = backend.tissue, backend.arms["psm1"]
    g = tissue.geometry
    top = float(tissue.top_depth_mm()[np.searchsorted(g.s_edges, S_MM) - 1])
    target = to_base(backend, "psm1", g.to_world(np.array([S_MM, 0.0, top - 0.5])))
    axis = to_base(backend, "psm1", g.to_world(np.array([S_MM, 0.0, top + 0.5]))) - target
    along = to_base(backend, "psm1", g.to_world(np.array([S_MM + 1.0, 0.0, top - 0.5]))) - target
    hover = Pose.from_position(target, axis / np.linalg.norm(axis), along)
    arm.move_cp(hover.translated(-hover.tool_axis * 0.02), 0.02).wait(20)
    arm.move_cp(hover, 0.005).wait(20)
    live = []
    backend.world.on_step(lambda: live.append(len(tissue.live)))
    arm.jaw.move_jp(math.radians(50), math.radians(90)).wait(5)
    assert max(live) > 0, "no element was live: the test would pass whatever the jaws did"
    assert tissue.breaks == []
    assert tissue.exposure_fraction(2.0) == pytest.approx(1.0)


def _grasp_and_pull(be, pull_mm=(0.0, 8.0, 8.0)):
    arm = be.arms["psm2"]
    point = to_base(be, "psm2", be.top_layer.grasp_point_world)
    arm.move_cp(Pose.from_position(point + np.array([0, 0, 0.02])), 0.02).wait(20)
    arm.jaw.move_jp(math.radians(45), math.radians(90)).wait(5)
    arm.move_cp(Pose.from_position(point), 0.01).wait(20)
    arm.jaw.move_jp(0.0, math.radians(90)).wait(5)
    arm.move_cp(Pose.from_position(point + np.asarray(pull_mm) / 1000.0), 0.005).wait(20)
    return arm


def test_the_retractor_holds_the_top_layer_under_a_constant_pull(backend):
    arm = _grasp_and_pull(backend)
    top = backend.top_layer
    backend.world.sleep(5.0)
    assert top.grasp is not None and arm.jaw.holding_lost() is None
    assert np.linalg.norm(top.held_point() - arm.body.tip_world_mm()) < 1.0, "the flap does not follow the jaws"
    assert np.linalg.norm(top.held_point() - top.grasp_point_world) > 10.0, "the flap was not pulled away"
    assert top.tension_n() == pytest.approx(backend.options.tissue.tension_n, rel=0.05)
    arm.jaw.move_jp(math.radians(45), math.radians(90)).wait(5)  # let go: the layer springs back
    backend.world.sleep(2.0)
    assert top.grasp is None and top.displacement_mm() < 0.5


def test_a_grip_weaker_than_the_tissue_pull_slips_and_says_why(backend):
    arm = _grasp_and_pull(backend)
    backend.top_layer.weaken_grip(0.5)
    backend.world.sleep(1.0)
    reason = arm.jaw.holding_lost()
    assert reason is not None and "slipped" in reason and "psm2" in reason
    assert backend.top_layer.grasp is None


def test_closing_the_jaws_away_from_the_flap_grasps_nothing_and_says_so(backend):
    arm = backend.arms["psm2"]
    arm.jaw.move_jp(math.radians(45), math.radians(90)).wait(5)
    arm.jaw.move_jp(0.0, math.radians(90)).wait(5)
    assert backend.top_layer.grasp is None
    assert "hold nothing" in arm.jaw.holding_lost()
