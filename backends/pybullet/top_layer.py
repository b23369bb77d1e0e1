"""The top tissue layer's flap and the retractor's grasp on it.

The flap is a small body lying on the phantom where the retractor grasps (``top_layer_uv_mm``),
pulled back to its rest place by a force-limited constraint: whenever it is displaced, the tissue
pulls it back with ``tension_n`` (the constant counter-traction of the paper). Closing a jaw with
the tool tip within ``grasp_reach_mm`` of the flap's grasp point attaches the flap to the jaw with
a force-limited constraint (``grip_force_n``); opening the jaw lets go. Each step the monitor
checks that the flap stays in the jaws: once it has slipped ``slip_mm`` the grasp is lost, the
attachment is removed and the jaw reports why (``holding_lost``).
"""

from __future__ import annotations

import numpy as np

from backends.pybullet.options import TissueOptions
from backends.pybullet.units import FORCE_PER_N, MM_PER_M, newtons
from backends.pybullet.world import World

FLAP_HALF_MM = (6.0, 6.0, 0.75)
FLAP_MASS_KG = 0.01
FLAP_RGBA = (0.78, 0.45, 0.42, 1.0)


class TopLayer:
    def __init__(self, world: World, phantom, uv_mm, options: TissueOptions, orientation):
        self.world = world
        self.options = options
        c = world.client
        self.rest_world = phantom.pose.to_camera(np.array([uv_mm[0], uv_mm[1], -FLAP_HALF_MM[2]]))
        self.grasp_point_world = phantom.pose.to_camera(np.array([uv_mm[0], uv_mm[1], 0.0]))
        """Where a tip closing on the flap grasps it (its underside, on the phantom's surface)."""
        visual = c.createVisualShape(c.GEOM_BOX, halfExtents=list(FLAP_HALF_MM), rgbaColor=list(FLAP_RGBA))
        # a multibody (not a maximal-coordinates rigid body): PyBullet attaches those to an arm's link
        self.body = c.createMultiBody(FLAP_MASS_KG, -1, visual, self.rest_world.tolist(), orientation)
        c.changeDynamics(self.body, -1, linearDamping=0.9, angularDamping=0.9)
        c.setCollisionFilterGroupMask(self.body, -1, 0, 0)
        self.pull = c.createConstraint(self.body, -1, -1, -1, c.JOINT_POINT2POINT, [0, 0, 0], [0, 0, 0], self.rest_world.tolist())
        c.changeConstraint(self.pull, maxForce=options.tension_n * FORCE_PER_N)
        self.grasp: dict | None = None
        self.grip_force_n = options.grip_force_n
        self.events: list[dict] = []

    def displacement_mm(self) -> float:
        position, _ = self.world.client.getBasePositionAndOrientation(self.body)
        return float(np.linalg.norm(np.asarray(position) - self.rest_world))

    def tension_n(self) -> float:
        """Force (N) the tissue pulls the flap back with, from the constraint's applied force."""
        forces = self.world.client.getConstraintState(self.pull)
        return newtons(float(np.linalg.norm(forces[:3])))

    # -- grasping -------------------------------------------------------------------------------
    def on_jaw_moved(self, arm, from_rad: float, to_rad: float) -> None:
        """The grasp monitor's listener on every jaw (see :class:`~backends.pybullet.psm.PyBulletJaw`)."""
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
        c.changeConstraint(cid, maxForce=self.grip_force_n * FORCE_PER_N)
        self.grasp = {"arm": arm, "constraint": cid, "local": np.asarray(local)}
        arm.jaw.lost = None
        self.events.append({"event": "grasped", "arm": arm.name, "t_s": round(self.world.now(), 4)})

    def _release(self, why: str) -> None:
        self.world.client.removeConstraint(self.grasp["constraint"])
        self.events.append({"event": why, "arm": self.grasp["arm"].name, "t_s": round(self.world.now(), 4)})
        self.grasp = None

    def weaken_grip(self, grip_force_n: float) -> None:
        """An injected fault: the jaws' grip drops to ``grip_force_n``."""
        self.grip_force_n = grip_force_n
        if self.grasp is not None:
            self.world.client.changeConstraint(self.grasp["constraint"], maxForce=grip_force_n * FORCE_PER_N)

    def after_step(self) -> None:
        if self.grasp is None:
            return
        c = self.world.client
        arm = self.grasp["arm"]
        position, orientation = c.getBasePositionAndOrientation(self.body)
        held, _ = c.multiplyTransforms(position, orientation, self.grasp["local"].tolist(), [0, 0, 0, 1])
        slip = float(np.linalg.norm(np.asarray(held) - arm.body.tip_world_mm()))
        if slip > self.options.slip_mm:
            tension = self.tension_n()
            arm.jaw.lost = f"the top layer slipped {slip:.1f} mm out of {arm.name}'s jaws (tissue pull {tension:.2f} N against a grip of {self.grip_force_n:.2f} N)"
            self._release("slipped")
            self.events[-1]["reason"] = arm.jaw.lost
