"""The top tissue layer's flap and the retractor's grasp on it.

The flap is a small body lying on the phantom where the retractor grasps (``top_layer_uv_mm``),
pulled back towards its rest place by the tissue: a force along the displacement of magnitude
``min(tension_n, tension_n * displacement / 3 mm)``, damped, so that once it is pulled more than
3 mm the pull is the constant ``tension_n`` (the paper's constant counter-traction). Closing a jaw with
the tool tip within ``grasp_reach_mm`` of the flap's grasp point attaches the flap to the jaw with
a force-limited constraint (``grip_force_n``); opening the jaw lets go. Each step the monitor
checks that the flap stays in the jaws: once it has slipped ``slip_mm`` the grasp is lost, the
attachment is removed and the jaw reports why (``holding_lost``).

Scene motion (``setup.scene.phantom.motion``, :meth:`TopLayer.follow`): the flap's rest place and
its grasp point belong to the tissue and move with it. A free flap moves with them (one rigid
step). A grasped flap stays in the retractor's jaws, which do not move (the arms stay): the tissue
under it moves away or towards it, so its displacement from the rest place, and with it the
tissue's pull, change by what the motion did (bounded by ``tension_n``, as for any pull). If the
pull then beats the grip, the flap slips out and the grasp is lost, as it would be on a real
retractor; nothing is teleported out of the jaws. Every move under a grasp is an event
(``tissue_moved_under_grasp``, with the displacement before and after).
"""

from __future__ import annotations

import numpy as np

from spm_builtins.backends.pybullet.options import TissueOptions
from spm_builtins.backends.pybullet.placement import Placement
from spm_builtins.backends.pybullet.units import FORCE_PER_N, MM_PER_M, newtons
from spm_builtins.backends.pybullet.world import World

FLAP_HALF_MM = (6.0, 6.0, 0.75)
FLAP_MASS_KG = 0.05
"""Light, as the arm's links are (the solver converges badly across large mass ratios), yet heavy
enough for the explicit spring and damper of the pull to stay stable at the physics rate
(omega dt ~ 0.8 at 120 Hz)."""
FULL_PULL_MM = 3.0
"""Displacement from which the tissue's pull is the full ``tension_n``."""
FLAP_RGBA = (0.78, 0.45, 0.42, 1.0)


class TopLayer:
    def __init__(self, world: World, phantom, uv_mm, options: TissueOptions, orientation):
        self.world = world
        self.options = options
        c = world.client
        self.rest_tissue = phantom.pose.to_camera(np.array([uv_mm[0], uv_mm[1], -FLAP_HALF_MM[2]]))
        """The flap's rest place in the tissue frame (mm; the world before any scene motion)."""
        self.grasp_point_tissue = phantom.pose.to_camera(np.array([uv_mm[0], uv_mm[1], 0.0]))
        """Where a tip closing on the flap grasps it (its underside, on the phantom's surface), tissue frame."""
        self.placement = Placement.identity()
        """Where the tissue frame is in the world now (:meth:`follow`)."""
        visual = c.createVisualShape(c.GEOM_BOX, halfExtents=list(FLAP_HALF_MM), rgbaColor=list(FLAP_RGBA))
        # a multibody (not a maximal-coordinates rigid body): PyBullet attaches those to an arm's link
        shape = c.createCollisionShape(c.GEOM_BOX, halfExtents=list(FLAP_HALF_MM))  # for its inertia; it collides with nothing
        self.body = c.createMultiBody(FLAP_MASS_KG, shape, visual, self.rest_world.tolist(), orientation)
        c.changeDynamics(self.body, -1, linearDamping=0.0, angularDamping=0.9, maxJointVelocity=1e4, activationState=c.ACTIVATION_STATE_DISABLE_SLEEPING)
        c.setCollisionFilterGroupMask(self.body, -1, 0, 0)
        self.stiffness = options.tension_n * FORCE_PER_N / FULL_PULL_MM
        self.damping = 1.2 * np.sqrt(self.stiffness * FLAP_MASS_KG)  # 0.6 x critical
        self.pull_world = np.zeros(3)
        """The tissue's pull on the flap at the last step (world force units)."""
        world.before_step(self.apply_pull)
        self.grasp: dict | None = None
        self.grip_force_n = options.grip_force_n
        self.events: list[dict] = []
        self._steps = 0

    @property
    def rest_world(self) -> np.ndarray:
        """The flap's rest place in the world now (mm)."""
        return self.placement.to_world(self.rest_tissue)

    @property
    def grasp_point_world(self) -> np.ndarray:
        """The grasp point in the world now (mm): where the retractor must close to hold the flap."""
        return self.placement.to_world(self.grasp_point_tissue)

    def follow(self, placement: Placement) -> None:
        """The tissue moved to ``placement``: a free flap moves with it (pose and velocity, one rigid
        step); a grasped one stays in the jaws and only its rest place moves (see the module)."""
        c = self.world.client
        step = self.placement.inverse().then(placement)
        before = self.displacement_mm()
        self.placement = placement
        if self.grasp is None:
            position, orientation = c.getBasePositionAndOrientation(self.body)
            linear, angular = c.getBaseVelocity(self.body)
            c.resetBasePositionAndOrientation(self.body, *step.world_pose(position, orientation))
            c.resetBaseVelocity(self.body, step.rotate(linear).tolist(), step.rotate(angular).tolist())
            return
        self.events.append({
            "event": "tissue_moved_under_grasp", "arm": self.grasp["arm"].name, "t_s": round(self.world.now(), 4),
            "displacement_before_mm": round(before, 3), "displacement_after_mm": round(self.displacement_mm(), 3),
        })

    def displacement_mm(self) -> float:
        position, _ = self.world.client.getBasePositionAndOrientation(self.body)
        return float(np.linalg.norm(np.asarray(position) - self.rest_world))

    def tension_n(self) -> float:
        """Force (N) the tissue pulled the flap back with at the last step (damping excluded)."""
        return newtons(float(np.linalg.norm(self.pull_world)))

    def apply_pull(self) -> None:
        """The tissue's pull, applied before every step (PyBullet clears external forces after it)."""
        c = self.world.client
        position, _ = c.getBasePositionAndOrientation(self.body)
        velocity, _ = c.getBaseVelocity(self.body)
        offset = np.asarray(position) - self.rest_world
        distance = float(np.linalg.norm(offset))
        magnitude = min(self.options.tension_n * FORCE_PER_N, self.stiffness * distance)
        self.pull_world = -offset / distance * magnitude if distance > 1e-9 else np.zeros(3)
        force = self.pull_world - self.damping * np.asarray(velocity)
        c.applyExternalForce(self.body, -1, force.tolist(), list(position), c.WORLD_FRAME)

    # -- grasping -------------------------------------------------------------------------------
    def on_jaw_moved(self, arm, from_rad: float, to_rad: float) -> None:
        """The grasp monitor's listener on every jaw (see :class:`~spm_builtins.backends.pybullet.psm.PyBulletJaw`)."""
        if to_rad > from_rad and self.grasp is not None and self.grasp["arm"] is arm:
            self._release("released")
        elif to_rad < from_rad and self.grasp is None:
            tip = arm.body.tip_world_mm()
            if np.linalg.norm(tip - self.grasp_point_world) <= self.options.grasp_reach_mm:
                self._attach(arm, tip)

    def _attach(self, arm, tip_world: np.ndarray) -> None:
        c = self.world.client
        position, orientation = c.getBasePositionAndOrientation(self.body)
        inv_pos, inv_orn = c.invertTransform(position, orientation)
        local, _ = c.multiplyTransforms(inv_pos, inv_orn, tip_world.tolist(), [0, 0, 0, 1])
        tip_local = [0.0, 0.0, arm.body.psm.tip_length_m * MM_PER_M]
        cid = c.createConstraint(arm.body.id, arm.body.tip_link, self.body, -1, c.JOINT_POINT2POINT, [0, 0, 0], tip_local, list(local))
        c.changeConstraint(cid, maxForce=self.grip_force_n * FORCE_PER_N, erp=0.9)
        self.grasp = {"arm": arm, "constraint": cid, "local": np.asarray(local)}
        arm.jaw.lost = None
        self.events.append({"event": "grasped", "arm": arm.name, "t_s": round(self.world.now(), 4)})

    def _release(self, why: str) -> None:
        grasp = self.grasp
        if grasp is None:  # nothing held
            return
        self.world.client.removeConstraint(grasp["constraint"])
        self.events.append({"event": why, "arm": grasp["arm"].name, "t_s": round(self.world.now(), 4)})
        self.grasp = None

    def why_empty(self, arm) -> str | None:
        """Why ``arm``'s jaws hold nothing, or None if they hold the flap."""
        if self.grasp is not None and self.grasp["arm"] is arm:
            return None
        gap = float(np.linalg.norm(arm.body.tip_world_mm() - self.grasp_point_world))
        return f"{arm.name}'s jaws hold nothing: they closed {gap:.1f} mm from the top layer's grasp point (reach {self.options.grasp_reach_mm:g} mm)"

    def weaken_grip(self, grip_force_n: float, arm: str | None = None) -> None:
        """An injected fault: the grip of ``arm``'s jaws (any arm's when None) drops to ``grip_force_n``."""
        if arm is not None and self.grasp is not None and self.grasp["arm"].name != arm:
            return
        self.grip_force_n = grip_force_n
        if self.grasp is not None:
            self.world.client.changeConstraint(self.grasp["constraint"], maxForce=grip_force_n * FORCE_PER_N)

    def held_point(self) -> np.ndarray | None:
        """Where on the flap the jaws hold it, in the world (mm); None when not grasped."""
        if self.grasp is None:
            return None
        c = self.world.client
        position, orientation = c.getBasePositionAndOrientation(self.body)
        held, _ = c.multiplyTransforms(position, orientation, self.grasp["local"].tolist(), [0, 0, 0, 1])
        return np.asarray(held)

    def after_step(self) -> None:
        """Every 4th step (30 Hz at 120 Hz physics): has the flap slipped out of the jaws?"""
        self._steps += 1
        if self.grasp is None or self._steps % 4:
            return
        arm = self.grasp["arm"]
        slip = float(np.linalg.norm(self.held_point() - arm.body.tip_world_mm()))
        if slip > self.options.slip_mm:
            tension = self.tension_n()
            arm.jaw.lost = f"the top layer slipped {slip:.1f} mm out of {arm.name}'s jaws (tissue pull {tension:.2f} N against a grip of {self.grip_force_n:.2f} N)"
            self._release("slipped")
            self.events[-1]["reason"] = arm.jaw.lost
