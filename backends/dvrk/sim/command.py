"""``spm dvrk-sim``: simulated PSMs on the dVRK's ROS topics (and, with ``--scene``, the workflow's world).

Exit codes: 0 stopped (Ctrl-C, SIGTERM or ``--duration-s``), 2 bad input or no ROS / master.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path

from spm.cli.command import Command
from spm.cli.common import UsageError


def _vec3(text: str) -> list[float]:
    try:
        v = [float(p) for p in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in mm, got {text!r}")
    return v


class DvrkSim(Command):
    name = "dvrk-sim"
    summary = "serve simulated dVRK PSMs (and a workflow's phantom and cameras) on ROS 1 topics"

    def add_arguments(self, p: argparse.ArgumentParser) -> None:
        p.description = (
            "A ROS 1 node serving simulated PSMs with the dVRK 2.x CRTK topics (measured_cp, operating_state, move_cp, ...) at "
            "100 Hz. It owns simulated time: it sets /use_sim_time and publishes /clock, --rate times faster than real time; "
            "start it before spm run. ROS_MASTER_URI names the master. Faults: --fault ARM:KIND@N (on the N-th move command) or "
            "ARM:KIND+S (after S simulated seconds), or publish 'ARM KIND' on /dvrk_sim/inject; KIND: fault, stale, replay, fresh, unstamped, drop, reset."
        )
        p.add_argument("--scene", type=Path, metavar="WORKFLOW", help="serve this workflow's arms, setup.scene and cameras (phantom images)")
        p.add_argument("--arms", default="PSM1", help="comma-separated arm namespaces without --scene (default PSM1)")
        p.add_argument("--rate", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
        p.add_argument("--state-rate-hz", type=float, default=100.0, help="state publishing rate, wall (default 100)")
        p.add_argument("--fps", type=float, default=10.0, help="camera frames per wall second with --scene (default 10)")
        p.add_argument("--dvrk-version", default=None, help="2.2+ PoseStamped, 2.0/2.1 TransformStamped for *_cp (default: the workflow's, else 2.2)")
        p.add_argument("--home-mm", type=_vec3, default=[0.0, 0.0, -40.0], help="home tip position in the base frame without --scene (default 0,0,-40)")
        p.add_argument("--disabled", action="store_true", help="start DISABLED and not homed (default: ENABLED, homed, tool engaged)")
        p.add_argument("--no-tool", action="append", default=[], metavar="ARM", help="this arm has no tool: Cartesian commands are refused")
        p.add_argument("--homing-s", type=float, default=1.0, help="simulated time to home (default 1)")
        p.add_argument("--engage-s", type=float, default=0.5, help="simulated time to engage the tool after homing (default 0.5)")
        p.add_argument("--move-speed-mm-s", type=float, default=50.0, help="speed of move_cp trajectories (default 50)")
        p.add_argument("--angular-speed-deg-s", type=float, default=90.0, help="rotation rate of move_cp trajectories (default 90): a move lasts the longer of distance/speed and angle/rate")
        p.add_argument("--fault", action="append", default=[], metavar="ARM:KIND@N|ARM:KIND+S", help="inject a fault (repeatable)")
        p.add_argument("--marker", metavar="ARM", help="draw the hand-eye tool-tip checkerboard at this arm's tip (with --scene)")
        p.add_argument("--seed", type=int, default=1, help="seed of the camera noise")
        p.add_argument("--truth-out", type=Path, help="write the simulator's ground truth (dissections, exposure) here as JSON at exit")
        p.add_argument("--nice", type=int, default=-10, help="scheduling priority of the arm node (default -10; best effort)")
        p.add_argument(
            "--rt-priority",
            type=int,
            default=10,
            help="real-time priority (SCHED_FIFO, 1-99) of the arm node, as the dVRK console's control loop; 0: none (default 10; "
            "needs root or CAP_SYS_NICE, else a warning and --nice alone: on a loaded machine the state may then be late)",
        )
        p.add_argument(
            "--ros", type=int, choices=(1, 2), default=None,
            help="ROS 1 (a master, ROS_MASTER_URI) or ROS 2 (rclpy, make ros2; ROS_DOMAIN_ID); default: the workflow's setup.backends.dvrk.ros, else $ROS_VERSION, else 1",
        )
        p.add_argument("--duration-s", type=float, help="stop after this many wall seconds")

    def run(self, args: argparse.Namespace) -> int:
        from spm.backend import BackendError
        from spm_builtins.backends.dvrk.sim import faults
        from spm_builtins.backends.dvrk.sim.psm import SimPSM, home_pose

        if not 0 <= args.rt_priority <= 99:
            raise UsageError(f"--rt-priority must be 0 (none) to 99, got {args.rt_priority}")
        for name, value in (
            ("--rate", args.rate), ("--state-rate-hz", args.state_rate_hz), ("--fps", args.fps), ("--move-speed-mm-s", args.move_speed_mm_s),
            ("--angular-speed-deg-s", args.angular_speed_deg_s),
        ):
            if not value > 0:
                raise UsageError(f"{name} must be positive, got {value:g}")
        try:
            triggers = [faults.parse(f) for f in args.fault]
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        cameras, truth, camera_topics, version, ros = None, {}, {}, args.dvrk_version, args.ros
        common = dict(move_speed_m_s=args.move_speed_mm_s / 1000.0, angular_speed_rad_s=math.radians(args.angular_speed_deg_s), homing_s=args.homing_s, engage_s=args.engage_s, ready=not args.disabled)
        no_tool = {a.lower() for a in args.no_tool}
        psms = {}
        if args.scene is not None:
            wf = self._workflow(args.scene)
            opts = wf.backend_options
            version = version or opts.dvrk_version
            ros = ros or (None if opts.ros is None and opts.transport is None else int(opts.transport_name()[-1]))
            for arm, cfg in wf.setup.arms.items():
                ns = opts.namespace(arm)
                tool = arm not in no_tool and ns.strip("/").lower() not in no_tool
                psms[arm] = (ns, SimPSM(ns.strip("/"), home_pose([v / 1000.0 for v in cfg.safe_pose.position_mm]), tool=tool, **common))
            from spm_builtins.backends.dvrk.sim.world import scene_truth

            if args.marker and (args.marker not in wf.setup.arms or wf.scene.mount(args.marker) is None):
                raise UsageError(f"--marker {args.marker}: not a mounted arm of {args.scene} ({', '.join(wf.setup.arms)})")
            truth = scene_truth(wf.setup, wf.scene)
            if wf.scene.phantom is not None:
                camera_topics = {cam: opts.camera(cam).topics(cam) for cam in wf.setup.cameras if opts.camera(cam).source == "ros"}
        else:
            if args.marker:
                raise UsageError("--marker needs --scene (the marker is drawn into the scene's cameras)")
            try:
                home = home_pose([v / 1000.0 for v in args.home_mm])
            except ValueError as exc:
                raise UsageError(f"--home-mm: {exc}") from None
            for ns in (a.strip().strip("/") for a in args.arms.split(",") if a.strip()):
                psms[ns] = (f"/{ns}", SimPSM(ns, home, tool=ns.lower() not in no_tool, **common))
            if not psms:
                raise UsageError("--arms: give at least one namespace")
        from spm_builtins.backends.dvrk.options import DvrkOptions

        try:
            cp_message = DvrkOptions(dvrk_version=version or "2.2").cp_message()
        except Exception:  # noqa: BLE001 - pydantic's message names the pattern
            raise UsageError(f"--dvrk-version {version!r}: expected 2.N") from None
        ros = ros or int(DvrkOptions().transport_name()[-1])  # $ROS_VERSION, else 1
        log = lambda text: print(text, file=sys.stderr, flush=True)
        from spm_builtins.backends.dvrk.sim.node import SimNode

        node_class: type[SimNode] = SimNode
        try:
            if ros == 2:
                from spm_builtins.backends.dvrk.ros2.env import activate
                from spm_builtins.backends.dvrk.ros2.sim_node import Ros2SimNode

                activate()
                node_class = Ros2SimNode
            else:
                from spm_builtins.backends.dvrk.ros1.node import check_master, import_ros

                import_ros()
                check_master()
            if camera_topics:
                from spm_builtins.backends.dvrk.sim.cameras import CameraProcess

                cameras = CameraProcess(args.scene, list(psms), camera_topics, args.fps, args.seed, args.marker, args.truth_out, ros=ros)
                try:
                    cameras.start()
                except RuntimeError as exc:
                    raise UsageError(str(exc)) from None
            from spm_builtins.backends.dvrk.priority import set_nice, set_realtime

            # after the camera process started: rendering keeps the normal priority; the arm node's
            # ROS threads, started by node.start(), inherit this thread's
            set_nice(args.nice, lambda why: log(f"dvrk-sim: warning: --nice {args.nice}: {why}; the state may be late on a loaded machine"))
            set_realtime(args.rt_priority, lambda why: log(f"dvrk-sim: warning: --rt-priority {args.rt_priority}: {why}; the state may be late on a loaded machine"))
            node = node_class(psms, rate=args.rate, state_rate_hz=args.state_rate_hz, cp_message=cp_message, cameras=cameras, truth=truth, triggers=triggers, truth_out=args.truth_out, log=log)
            node.start()
        except BackendError as exc:
            if cameras is not None:
                cameras.stop()
            raise UsageError(str(exc)) from None
        previous = {s: signal.signal(s, lambda *_: node.stop()) for s in (signal.SIGINT, signal.SIGTERM)}
        arms = ", ".join(f"{k} on {ns}" for k, (ns, _p) in psms.items())
        cams = ", ".join(f"{c} on {t['left']} / {t['right']}" for c, t in camera_topics.items()) or "none"
        log(f"dvrk-sim: serving {arms} (ROS {ros}, dVRK {version or '2.2'}, {'PoseStamped' if cp_message == 'pose' else 'TransformStamped'}); cameras: {cams}; rate {args.rate:g}x")
        try:
            node.run(args.duration_s)
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
            node.shutdown()
            log(f"dvrk-sim: stopped at simulated t = {node.sim_t:.2f} s")
        return 0

    @staticmethod
    def _workflow(path: Path):
        from spm.cli.common import report_workflow_error
        from spm.diagnostics import WorkflowError
        from spm.plan.validate import validate_file

        try:
            return validate_file(path, backend="dvrk")
        except WorkflowError as exc:
            report_workflow_error(exc, False)
            raise UsageError(f"{path}: not a valid workflow for the dvrk backend (see above)") from None
