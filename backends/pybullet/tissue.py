"""The phantom's bodies in PyBullet: the bottom layer, the connective layer as an array of
breakable fibre constraints, and the record of what broke.

Each connective element (bin ``i`` along the line, layer ``k`` in depth; see
:class:`~spm_builtins.backends.pybullet.groove.GrooveGeometry`) is held in place by a fibre: a fixed constraint to
the bottom layer whose force is limited to ``fibre_strength_n``. Elements the jaws touch are pushed
by real contacts; a fibre stretched beyond ``fibre_break_mm`` breaks and its element is torn out
(removed), which deepens the groove there. Nothing is scripted: an element breaks only if a jaw
pushed it far enough.

To keep the solver cheap, only elements a tool tip can reach are simulated ("live": dynamic bodies
with their fibre, colliding with the jaws): those of the bins within :data:`REACH_MM` of the tip
along the line, from the top down to :data:`BELOW_TIP_MM` below the tip. The other intact
elements are drawn, static and collision-free, as one mesh of one box per bin (its intact stack
below the live elements), rebuilt whenever elements go live or back; an element returns to it,
unbroken, when the tip leaves its bin.

Scene motion (``setup.scene.phantom.motion``): every body here is built in the tissue frame (the
world as it was before any motion) and placed in the world by :attr:`Tissue.placement`;
:meth:`Tissue.follow` moves them all (the bottom layer, the static stacks, the live elements with
their velocities) by one rigid increment, so that every fibre and cohesion constraint stays exactly
as stretched as it was. Anchors, rest offsets and the reach test are kept in the tissue frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from spm_builtins.backends import quaternion
from spm_builtins.backends.phantom import Phantom
from spm_builtins.backends.pybullet.groove import GrooveGeometry
from spm_builtins.backends.pybullet.meshes import Mesh, box_mesh, boxes_mesh, surface_mesh, write_textures
from spm_builtins.backends.pybullet.options import TissueOptions
from spm_builtins.backends.pybullet.placement import Placement
from spm_builtins.backends.pybullet.units import FORCE_PER_N
from spm_builtins.backends.pybullet.world import World

GROUP_JAW, GROUP_ELEMENT = 1, 2
"""Collision groups: jaws collide with live elements only; nothing else collides."""
ELEMENT_MASS_KG = 0.002
REACH_MM = 5.5
"""A bin goes live when a tip is within this distance of it along the line (jaw span / 2 + margin)."""
ABOVE_MM = 3.0
"""...and at most this far above its top intact layer."""
BELOW_TIP_MM = 1.0
"""Layers whose top lies more than this below the tool tip stay static (the jaws cannot reach them)."""
CREASE_MM = 0.5
"""How much deeper the connective layer's visible top is on the line than at the groove's walls."""


@dataclass
class Live:
    body: int
    fibre: int
    anchor_mm: np.ndarray
    """Where the element rests, in the tissue frame (mm)."""


class Tissue:
    def __init__(self, world: World, phantom: Phantom, options: TissueOptions, folder):
        self.world = world
        self.phantom = phantom
        self.options = options
        self.geometry = g = GrooveGeometry(phantom, options)
        c = world.client
        textures = write_textures(phantom, folder)
        self.textures = {name: c.loadTexture(str(path)) for name, path in textures.items()}
        material = phantom.texture.material
        self.specular = [material.specular] * 3
        surface = surface_mesh(g)
        self.base = c.createMultiBody(0, -1, surface.visual_shape(c), useMaximalCoordinates=True)
        c.changeVisualShape(self.base, -1, textureUniqueId=self.textures["surface"], rgbaColor=[1, 1, 1, 1], specularColor=self.specular)
        self.orientation = quaternion.from_matrix(g.rotation)
        """The line frame's orientation in the tissue frame (x, y, z, w)."""
        self.placement = Placement.identity()
        """Where the tissue frame is in the world now (scene motion; :meth:`follow`)."""
        self.intact = g.initially_intact()
        self.dormant_bodies: list[int] = []
        """The intact elements that are not live, drawn as one static mesh per texture."""
        self.live: dict[tuple[int, int], Live] = {}
        self.cohesion: dict[tuple[tuple[int, int], tuple[int, int]], tuple[int, np.ndarray]] = {}
        """(element, its next neighbour along the line) -> (constraint, rest offset in the tissue frame, mm)."""
        self.breaks: list[dict] = []
        """Every broken fibre: bin, layer, arc position and depth (mm), time (s), the arm that broke it."""
        self.tips: dict[str, Callable[[], np.ndarray]] = {}
        """Arm name -> function returning its tool tip in the world (mm); registered by the backend.
        The tissue compares it in its own frame (:attr:`placement`)."""
        self._steps = 0
        self._arm_near: dict[int, str] = {}
        self._layout: tuple | None = None
        """The live set as arrays for the per-step fibre check (:meth:`_live_layout`); None: stale."""
        self._stack_meshes: dict[tuple[int, int], Mesh] = {}
        """(bin, its first static layer) -> that stack's mesh in the tissue frame (built once)."""
        self._rebuild_dormant()

    # -- the truth ----------------------------------------------------------------------------
    def top_depth_mm(self) -> np.ndarray:
        """(bins,) depth of each bin's first intact layer (the groove's bottom where nothing is left)."""
        g = self.geometry
        first = np.where(self.intact.any(axis=1), self.intact.argmax(axis=1), g.shape[1])
        return g.w_edges[first]

    def groove_depth_mm(self) -> np.ndarray:
        """(bins,) the true groove depth on the line: the first intact layer's creased top there."""
        return self.top_depth_mm() + np.where(self.intact.any(axis=1), CREASE_MM, 0.0)

    def depth_at(self, s_mm):
        """True groove depth on the line (mm) at arc positions ``s_mm`` (the bin containing each)."""
        g = self.geometry
        i = np.clip(np.searchsorted(g.s_edges, s_mm, side="right") - 1, 0, g.shape[0] - 1)
        return self.groove_depth_mm()[i]

    def exposure_fraction(self, target_depth_mm: float) -> float:
        """Fraction of the line (bins whose centre lies on it) dissected to ``target_depth_mm``."""
        return float(np.mean(self.groove_depth_mm()[self._on_line()] >= target_depth_mm - 1e-9))

    def _on_line(self) -> np.ndarray:
        """The bins whose centre lies on the dissection line (bool, per bin)."""
        g = self.geometry
        return (g.s_centres >= 0) & (g.s_centres <= self.phantom.segment.length_mm)

    def line_points(self) -> tuple[np.ndarray, np.ndarray]:
        """The true dissection line now: the bins' arc positions on the line (N,) and the groove's
        bottom there in the world (N, 3), mm (it follows the scene's motion)."""
        g = self.geometry
        on_line = self._on_line()
        s = g.s_centres[on_line]
        srw = np.column_stack([s, np.zeros_like(s), self.groove_depth_mm()[on_line]])
        return s, self.placement.to_world(g.to_world(srw))

    def to_line(self, xyz_world_mm: np.ndarray) -> np.ndarray:
        """(..., 3) world points (mm) -> line coordinates (s, r, w) of the tissue where it is now."""
        return self.geometry.to_line(self.placement.to_tissue(xyz_world_mm))

    # -- scene motion ---------------------------------------------------------------------------
    def follow(self, placement: Placement) -> None:
        """Move every body of the tissue to ``placement`` (tissue frame -> world) in one rigid step:
        the bottom layer and the static stacks to it, each live element by the same increment (its
        velocity turned with it), so that no fibre or cohesion constraint is stretched by the move."""
        c = self.world.client
        step = self.placement.inverse().then(placement)
        self.placement = placement
        for body in [self.base, *self.dormant_bodies]:
            c.resetBasePositionAndOrientation(body, placement.translation_mm.tolist(), placement.orientation)
        for live in self.live.values():
            position, orientation = c.getBasePositionAndOrientation(live.body)
            linear, angular = c.getBaseVelocity(live.body)
            c.resetBasePositionAndOrientation(live.body, *step.world_pose(position, orientation))
            c.resetBaseVelocity(live.body, step.rotate(linear).tolist(), step.rotate(angular).tolist())

    # -- arms ---------------------------------------------------------------------------------
    def add_arm(self, name: str, body_id: int, jaw_links: list[int], other_links: list[int], tip) -> None:
        """Make ``jaw_links`` of ``body_id`` collide with live elements (and nothing else collide)."""
        c = self.world.client
        for link in jaw_links:
            c.setCollisionFilterGroupMask(body_id, link, GROUP_JAW, GROUP_ELEMENT)
        for link in [-1, *other_links]:
            c.setCollisionFilterGroupMask(body_id, link, 0, 0)
        self.tips[name] = tip

    # -- stepping -----------------------------------------------------------------------------
    def after_step(self) -> None:
        """Every step: check the live fibres; every 4th step, which bins should be live."""
        self._steps += 1
        if self._steps % 4 == 0:
            self._update_live()
        if self.live:
            self._check_fibres()

    def _wanted(self) -> dict[int, tuple[str, int]]:
        """Bins a tip can reach: bin -> (the nearest arm, the deepest layer index its tip can touch)."""
        g = self.geometry
        top = self.top_depth_mm()
        wanted: dict[int, tuple[str, int]] = {}
        for arm, tip in self.tips.items():
            s, r, w = self.to_line(tip())
            if w < -(ABOVE_MM + REACH_MM) or abs(r) > g.tissue.groove_surface_width_mm / 2 + REACH_MM:
                continue
            deepest = int(np.searchsorted(g.w_edges[:-1], w + BELOW_TIP_MM, side="right")) - 1
            for i in np.flatnonzero((np.abs(g.s_centres - s) <= REACH_MM) & (w >= top - ABOVE_MM)):
                arm_now, k_now = wanted.get(int(i), (arm, -1))
                wanted[int(i)] = (arm_now, max(k_now, deepest))
        return wanted

    def _update_live(self) -> None:
        wanted = self._wanted()
        changed = False
        for i in list(self.live_bins() - wanted.keys()):
            self._deactivate(i)
            changed = True
        new_keys: list[tuple[int, int]] = []
        for i, (_, deepest) in wanted.items():
            new_keys += self._activate(i, deepest)
        self._join_neighbours(new_keys)
        if changed or new_keys:
            self._rebuild_dormant()
        self._arm_near = {i: arm for i, (arm, _) in wanted.items()}

    def live_bins(self) -> set[int]:
        """Bins with live elements."""
        return {i for i, _ in self.live}

    def _live_layout(self) -> tuple:
        """The live elements and cohesion fibres as arrays, rebuilt only when either set changes:
        (keys, bodies, anchors (N, 3), cohesion pairs, their two element indices, rest offsets)."""
        if self._layout is None:
            keys = list(self.live)
            index = {key: n for n, key in enumerate(keys)}
            pairs = list(self.cohesion)
            self._layout = (
                keys,
                [self.live[key].body for key in keys],
                np.array([self.live[key].anchor_mm for key in keys]).reshape(-1, 3),
                pairs,
                np.array([index[p[0]] for p in pairs], int),
                np.array([index[p[1]] for p in pairs], int),
                np.array([self.cohesion[p][1] for p in pairs]).reshape(-1, 3),
            )
        return self._layout

    def _check_fibres(self) -> None:
        c = self.world.client
        keys, bodies, anchors, pairs, ia, ib, rest = self._live_layout()
        positions = self.placement.to_tissue(np.array([c.getBasePositionAndOrientation(body)[0] for body in bodies]).reshape(-1, 3))
        if pairs:
            for n in np.flatnonzero(np.linalg.norm(positions[ib] - positions[ia] - rest, axis=1) > self.options.cohesion_break_mm):
                c.removeConstraint(self.cohesion.pop(pairs[n])[0])
                self._layout = None
        stretch = np.linalg.norm(positions - anchors, axis=1)
        for n in np.flatnonzero(stretch > self.options.fibre_break_mm):
            self._break(keys[n], float(stretch[n]))

    def _break(self, key: tuple[int, int], stretch_mm: float) -> None:
        c = self.world.client
        self._layout = None
        self._unjoin(lambda pair: key in pair)
        live = self.live.pop(key)
        c.removeConstraint(live.fibre)
        c.removeBody(live.body)
        i, k = key
        self.intact[i, k] = False
        g = self.geometry
        self.breaks.append(
            {
                "bin": i,
                "layer": k,
                "s_mm": round(float(g.s_centres[i]), 3),
                "depth_mm": round(float(g.w_edges[k]), 3),
                "stretch_mm": round(stretch_mm, 3),
                "t_s": round(self.world.now(), 4),
                "arm": self._arm_near.get(i),
            }
        )

    # -- live elements and columns --------------------------------------------------------------
    def _texture_for(self, k: int) -> int:
        duct = self.phantom.params.duct
        if duct is not None and self.geometry.w_edges[k] >= duct.depth_mm - 1e-9:
            return self.textures["duct"]
        return self.textures["connective"]

    def _visual_body(self, centre_srw, half_srw, k: int, mass: float = 0.0, collision: bool = False) -> tuple[int, np.ndarray]:
        c = self.world.client
        """A box body (line coordinates) where the tissue is now; returns (body, its centre in the tissue frame)."""
        mesh, centre_tissue = box_mesh(self.geometry, centre_srw, half_srw, CREASE_MM)
        shape = c.createCollisionShape(c.GEOM_BOX, halfExtents=half_srw.tolist()) if collision else -1
        position, orientation = self.placement.world_pose(centre_tissue, self.orientation)
        body = c.createMultiBody(mass, shape, mesh.visual_shape(c), position, orientation, useMaximalCoordinates=True)
        c.changeVisualShape(body, -1, textureUniqueId=self._texture_for(k), rgbaColor=[1, 1, 1, 1], specularColor=self.specular)
        return body, centre_tissue

    def _rebuild_dormant(self) -> None:
        """Redraw the static intact elements: per bin, the stack below its live elements."""
        c = self.world.client
        for body in self.dormant_bodies:
            c.removeBody(body)
        self.dormant_bodies = []
        stacks: dict[int, list[Mesh]] = {}
        for i in range(self.geometry.shape[0]):
            layers = [k for k in np.flatnonzero(self.intact[i]) if (i, int(k)) not in self.live]
            if layers:
                k0 = int(layers[0])
                if (i, k0) not in self._stack_meshes:
                    self._stack_meshes[(i, k0)] = boxes_mesh(self.geometry, [self.geometry.column_box(i, k0)], CREASE_MM)
                stacks.setdefault(self._texture_for(k0), []).append(self._stack_meshes[(i, k0)])
        for texture, meshes in stacks.items():
            mesh = Mesh.merge(meshes)
            body = c.createMultiBody(0, -1, mesh.visual_shape(c), self.placement.translation_mm.tolist(), self.placement.orientation, useMaximalCoordinates=True)
            c.setCollisionFilterGroupMask(body, -1, 0, 0)
            c.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1], specularColor=self.specular)
            self.dormant_bodies.append(body)

    def _activate(self, i: int, deepest: int) -> list[tuple[int, int]]:
        """Make the intact elements of bin ``i`` down to layer ``deepest`` live; returns the new ones."""
        c = self.world.client
        strength = self.options.fibre_strength_n * FORCE_PER_N
        new = []
        for k in np.flatnonzero(self.intact[i][: max(deepest, -1) + 1]):
            key = (i, int(k))
            if key in self.live:
                continue
            centre, half = self.geometry.element_box(i, int(k))
            body, centre_tissue = self._visual_body(centre, half, int(k), mass=ELEMENT_MASS_KG, collision=True)
            c.setCollisionFilterGroupMask(body, -1, GROUP_ELEMENT, GROUP_JAW)
            c.changeDynamics(body, -1, linearDamping=0.9, angularDamping=0.9)
            # the child frame is in the bottom layer's own frame, which is the tissue frame wherever the layer is
            fibre = c.createConstraint(body, -1, self.base, -1, c.JOINT_FIXED, [0, 0, 0], [0, 0, 0], centre_tissue.tolist(), childFrameOrientation=self.orientation)
            c.changeConstraint(fibre, maxForce=strength)
            self.live[key] = Live(body, fibre, centre_tissue)
            new.append(key)
        if new:
            self._layout = None
        return new

    def _join_neighbours(self, keys: list[tuple[int, int]]) -> None:
        """Cohesion fibres between the new live elements ``keys`` and their live neighbours along the line."""
        c = self.world.client
        strength = self.options.cohesion_strength_n * FORCE_PER_N
        ds = self.geometry.tissue.element_length_mm
        for i, k in keys:
            for j in (i - 1, i + 1):
                a, b = ((j, k), (i, k)) if j < i else ((i, k), (j, k))
                if a not in self.live or b not in self.live or (a, b) in self.cohesion:
                    continue
                la, lb = self.live[a], self.live[b]
                cid = c.createConstraint(la.body, -1, lb.body, -1, c.JOINT_FIXED, [0, 0, 0], [ds, 0.0, 0.0], [0, 0, 0])
                c.changeConstraint(cid, maxForce=strength)
                self.cohesion[(a, b)] = (cid, lb.anchor_mm - la.anchor_mm)
                self._layout = None

    def _unjoin(self, which) -> None:
        for pair in [pair for pair in self.cohesion if which(pair)]:
            self.world.client.removeConstraint(self.cohesion.pop(pair)[0])
            self._layout = None

    def _deactivate(self, i: int) -> None:
        """Bin ``i``'s live elements back to the static mesh (unbroken, at their anchors)."""
        c = self.world.client
        self._unjoin(lambda pair: pair[0][0] == i or pair[1][0] == i)
        for key in [key for key in self.live if key[0] == i]:
            live = self.live.pop(key)
            c.removeConstraint(live.fibre)
            c.removeBody(live.body)
        self._layout = None
