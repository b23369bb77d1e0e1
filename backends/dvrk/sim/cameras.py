"""The simulator's cameras in a process of their own (their own ROS node and Python interpreter),
so that rendering never delays the arms' 100 Hz state.

The arm node shares with it, through :mod:`multiprocessing`: the simulated time (stamps of the
frames), each mounted arm's tip pose (the hand-eye marker), and a queue of jaw openings (the
dissections, applied to the phantom before the next frame). At stop it writes the ground truth
(dissections, exposure) to ``truth_out``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from pathlib import Path


class CameraProcess:
    """Parent-side handle of the camera process."""

    def __init__(self, workflow: Path, arms: list[str], topics: dict, fps: float, seed: int, marker_arm: str | None, truth_out: Path | None, ros: int = 1):
        ctx = mp.get_context("spawn")
        self.arms = arms
        self.sim_t = ctx.Value("d", 0.0, lock=False)
        self.tips = ctx.Array("d", 12 * len(arms), lock=False)
        self.events = ctx.Queue()
        self.stop_event = ctx.Event()
        self.ready = ctx.Event()
        self.failed = ctx.Queue()
        self.process = ctx.Process(
            target=camera_main,
            args=(str(workflow), arms, topics, fps, seed, marker_arm, str(truth_out) if truth_out else None, self.sim_t, self.tips, self.events, self.stop_event, self.ready, self.failed, ros),
            name="dvrk-sim-cameras",
            daemon=True,
        )

    def start(self, timeout_s: float = 60.0) -> None:
        self.process.start()
        deadline = time.monotonic() + timeout_s
        while not self.ready.wait(0.1):
            if not self.process.is_alive() or time.monotonic() > deadline:
                why = self.failed.get() if not self.failed.empty() else f"exit code {self.process.exitcode}"
                raise RuntimeError(f"the camera process did not start: {why}")

    def set_time(self, t_s: float) -> None:
        self.sim_t.value = t_s

    def set_tip(self, arm: str, pose) -> None:
        i = 12 * self.arms.index(arm)
        self.tips[i : i + 3] = [float(v) for v in pose.position]
        self.tips[i + 3 : i + 12] = [float(v) for v in pose.rotation.ravel()]

    def jaw_opened(self, arm: str, pose, angle_rad: float) -> None:
        self.events.put((arm, [float(v) for v in pose.position], float(angle_rad)))

    def stop(self, timeout_s: float = 10.0) -> None:
        self.stop_event.set()
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.terminate()


def _ros1_camera_node(topics):
    """(publishers per camera and topic key, Image, CameraInfo, convert, stamp, shutdown) on ROS 1."""
    import rospy
    from sensor_msgs.msg import CameraInfo, Image

    from spm_builtins.backends.dvrk.ros1 import convert

    rospy.init_node("dvrk_sim_cameras", disable_signals=True, disable_rostime=True)
    pubs = {cam: {k: rospy.Publisher(t, Image if k in ("left", "right") else CameraInfo, queue_size=2, latch=k.endswith("info")) for k, t in t_.items()} for cam, t_ in topics.items()}

    def stamp(msg, t):
        msg.header.stamp = rospy.Time.from_sec(t)
        return msg

    return pubs, Image, CameraInfo, convert, stamp, lambda: rospy.signal_shutdown("dvrk-sim cameras stopped")


def _ros2_camera_node(topics):
    """The same on ROS 2: CameraInfo transient-local (ROS 1 latches it), images keep-last 2."""
    from spm_builtins.backends.dvrk.ros2.env import activate

    activate()
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import CameraInfo, Image

    from spm_builtins.backends.dvrk.ros2 import convert
    from spm_builtins.backends.dvrk.ros2.transport import qos_profiles

    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("dvrk_sim_cameras", context=context, start_parameter_services=False)
    latched, state, _command = qos_profiles()
    images = QoSProfile(depth=2, reliability=state.reliability, durability=state.durability)
    pubs = {cam: {k: node.create_publisher(Image if k in ("left", "right") else CameraInfo, t, images if k in ("left", "right") else latched) for k, t in t_.items()} for cam, t_ in topics.items()}

    def stamp(msg, t):
        msg.header.stamp = convert.time_msg(t)
        return msg

    def shutdown():
        node.destroy_node()
        rclpy.shutdown(context=context)

    return pubs, Image, CameraInfo, convert, stamp, shutdown


def camera_main(workflow, arms, topics, fps, seed, marker_arm, truth_out, sim_t, tips, events, stop_event, ready, failed, ros=1) -> None:
    """The camera process: render the workflow's scene for each camera at ``fps`` (wall)."""
    import queue

    import numpy as np

    try:
        from spm.geometry import Pose
        from spm.plan.validate import validate_file
        from spm_builtins.backends.dvrk.pacing import WallPacer
        from spm_builtins.backends.dvrk.sim.world import SimWorld

        wf = validate_file(workflow, backend="dvrk")
        world = SimWorld(wf.setup, wf.scene, seed, marker_arm)
        pubs, Image, CameraInfo, convert, stamp, shutdown = (_ros2_camera_node if ros == 2 else _ros1_camera_node)(topics)
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which names it
        failed.put(f"{type(exc).__name__}: {exc}")
        return

    def update_tips() -> None:
        for k, arm in enumerate(arms):
            v = tips[12 * k : 12 * k + 12]
            world.tips[arm] = Pose(np.array(v[:3]), np.array(v[3:]).reshape(3, 3))

    for cam, p in pubs.items():
        for side, info in zip(("left", "right"), world.camera_infos(cam)):
            p[f"{side}_info"].publish(convert.fill_info(stamp(CameraInfo(), sim_t.value), info))
    ready.set()
    pacer, frames = WallPacer(1.0 / fps, stop_event.wait), 0
    while not stop_event.is_set():
        while True:
            try:
                arm, tip, angle = events.get_nowait()
            except queue.Empty:
                break
            world.jaw_opened(arm, tip, angle)
        update_tips()
        for cam, p in pubs.items():
            t = sim_t.value
            left, right = world.render(cam)
            p["left"].publish(convert.bgr_to_image(stamp(Image(), t), left))
            p["right"].publish(convert.bgr_to_image(stamp(Image(), t), right))
            frames += 1
        pacer.wait()
    while True:  # openings still queued count too
        try:
            world.jaw_opened(*events.get_nowait())
        except queue.Empty:
            break
    if truth_out:
        Path(truth_out).write_text(json.dumps({"frames": frames, "dissections": world.dissections, "exposure": world.exposure()}, indent=1))
    shutdown()
