"""The ROS 1 node of ``spm dvrk-sim``: serves :class:`~spm_builtins.backends.dvrk.sim.psm.SimPSM` arms (and a
:class:`~spm_builtins.backends.dvrk.sim.cameras.CameraProcess`) on the dVRK 2.x topics.

Time: the node owns the simulated time. It sets ``/use_sim_time`` (its own node keeps wall time)
and publishes ``/clock``; every tick (``state_rate_hz`` of wall time, 100 Hz by default) advances
simulated time by ``rate / state_rate_hz`` s, then publishes each arm's state stamped with it. At
``rate`` 1 that is the dVRK's 100 Hz; faster, the state still comes at 100 Hz of wall time.
Cameras render in their own process (:mod:`spm_builtins.backends.dvrk.sim.cameras`), stamped with the
simulated time at which rendering started. Ground truth goes to the parameters under ``/dvrk_sim``.

One thread does all the work, as the dVRK console's control loop does: the tick. The ROS receive
threads only decode a command and queue it (:attr:`SimNode.inbox`); the tick applies the queued
commands, advances the arms and publishes, each topic written to its subscribers' sockets from the
tick itself (rospy's synchronous publishing). On a loaded machine this is what keeps the 100 Hz
state on time (measured under two busy processes on two cores, issue 14): with the commands
applied under a lock from the receive threads and every message handed to one rospy writer thread
per subscriber, a tick of 2-5 ms of CPU took 30-225 ms of wall time, waiting for the lock and the
interpreter lock behind those threads, and its messages left later still or were dropped. After
set-up the objects that live for the whole run are moved out of the garbage collector's reach
(``gc.freeze``): a full collection over them paused the tick for 70-160 ms. A subscriber that
stops reading for :data:`SEND_TIMEOUT_S` is disconnected rather than stalling the tick.
"""

from __future__ import annotations

import gc
import json
import queue
import threading
import time
import warnings

from spm_builtins.backends.dvrk.pacing import WallPacer
from spm_builtins.backends.dvrk.ros1 import convert
from spm_builtins.backends.dvrk.ros1.crtk_msgs import OperatingState, StringStamped
from spm_builtins.backends.dvrk.sim.faults import parse_inject

NS = "/dvrk_sim"
SEND_TIMEOUT_S = 2.0
"""A subscriber whose socket takes no data for this long (wall s) is disconnected (it stopped
reading: its buffers are full); the tick, which writes to it, waits at most this long."""


class SimNode:
    def __init__(self, psms: dict, *, rate: float, state_rate_hz: float, cp_message: str, cameras=None, truth: dict | None = None, triggers=(), truth_out=None, log=print):
        """``psms``: name (setup arm name or namespace) -> (namespace, SimPSM); ``cameras``: a
        started :class:`~spm_builtins.backends.dvrk.sim.cameras.CameraProcess` (None: no cameras)."""
        self.psms = psms
        self.rate, self.period = rate, 1.0 / state_rate_hz
        self.cp_message = cp_message
        self.cameras = cameras
        self.truth = truth or {}
        self.triggers = list(triggers)
        self.truth_out = truth_out
        self.log = log
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        """(arm key, command, value) from the ROS receive threads, applied by the tick in arrival
        order; only the tick touches the SimPSMs and the publishers."""
        self.sim_t = 0.0
        self.ticks = 0
        self.tick_gaps = TickGaps()
        """The wall time between the starts of consecutive ticks: how late the state went out."""
        self._stop = threading.Event()
        if cameras is not None:
            for key, (_ns, psm) in psms.items():
                if key in cameras.arms:
                    psm.on_jaw_opened = lambda p, angle, arm=key: cameras.jaw_opened(arm, p.pose, angle)

    # -- set-up -------------------------------------------------------------------------------
    def start(self) -> None:
        import rosgraph
        import rospy

        from spm_builtins.backends.dvrk.ros1.node import check_master

        uri = check_master()
        master = rosgraph.Master("/dvrk_sim", master_uri=uri)
        master.setParam("/use_sim_time", False)  # this node itself runs on wall time
        rospy.init_node("dvrk_sim", disable_signals=True)
        self.rospy = rospy
        from geometry_msgs.msg import PoseStamped, TransformStamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Empty, String

        self.m = {"cp": PoseStamped if self.cp_message == "pose" else TransformStamped, "js": JointState, "Bool": Bool, "String": String, "OperatingState": OperatingState()}
        P = self._publisher
        self.clock_pub = P("/clock", Clock)
        self.Clock = Clock
        self.pubs: dict[str, dict] = {}
        self.subs = []
        for key, (ns, psm) in self.psms.items():
            cp, js = self.m["cp"], JointState
            self.pubs[key] = {
                "measured_cp": P(f"{ns}/measured_cp", cp),
                "setpoint_cp": P(f"{ns}/setpoint_cp", cp),
                "measured_js": P(f"{ns}/measured_js", js),
                "setpoint_js": P(f"{ns}/setpoint_js", js),
                "jaw/measured_js": P(f"{ns}/jaw/measured_js", js),
                "jaw/setpoint_js": P(f"{ns}/jaw/setpoint_js", js),
                "operating_state": P(f"{ns}/operating_state", OperatingState(), latch=True),
                "goal_reached": P(f"{ns}/goal_reached", Bool),
                "error": P(f"{ns}/error", String, latch=True),
                "warning": P(f"{ns}/warning", String, latch=True),
                "status": P(f"{ns}/status", String, latch=True),
            }
            S = rospy.Subscriber
            self.subs += [
                S(f"{ns}/move_cp", cp, self._cb, callback_args=(key, "move_cp"), tcp_nodelay=True),
                S(f"{ns}/servo_cp", cp, self._cb, callback_args=(key, "servo_cp"), tcp_nodelay=True),
                S(f"{ns}/jaw/move_jp", js, self._cb, callback_args=(key, "jaw/move_jp"), tcp_nodelay=True),
                S(f"{ns}/jaw/servo_jp", js, self._cb, callback_args=(key, "jaw/servo_jp"), tcp_nodelay=True),
                S(f"{ns}/hold", Empty, self._cb, callback_args=(key, "hold"), tcp_nodelay=True),
                S(f"{ns}/state_command", StringStamped(), self._cb, callback_args=(key, "state_command"), tcp_nodelay=True),
            ]
            psm.on_move_command = self._on_move_command
        self.subs.append(rospy.Subscriber(f"{NS}/inject", String, self._on_inject))
        truth = dict(self.truth)
        truth["arms"] = {key: ns for key, (ns, _psm) in self.psms.items()}
        truth["rate"] = self.rate
        rospy.set_param(NS, truth)
        self._publish_clock()
        rospy.set_param("/use_sim_time", True)
        gc.collect()
        gc.freeze()  # what lives for the whole run: a full collection no longer walks it

    def _publisher(self, topic: str, msg_class, latch: bool = False):
        """A synchronous publisher (no ``queue_size``: the tick writes to the sockets itself) with
        TCP_NODELAY, whose subscribers' sockets time out after :data:`SEND_TIMEOUT_S`."""
        import rospy

        listener = _SendTimeout()
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*explicit keyword argument 'queue_size'", category=SyntaxWarning)
            listener.publisher = rospy.Publisher(topic, msg_class, latch=latch, tcp_nodelay=True, subscriber_listener=listener)
        return listener.publisher

    # -- callbacks (rospy threads): decode and queue, nothing else -----------------------------
    def _cb(self, msg, args) -> None:
        key, what = args
        value: object
        if what in ("move_cp", "servo_cp"):
            value = convert.pose_from_msg(msg)
        elif what in ("jaw/move_jp", "jaw/servo_jp"):
            value = float(msg.position[0]) if msg.position else float("nan")
        elif what == "state_command":
            value = msg.string
        else:
            value = None
        self.inbox.put((key, what, value))

    def _apply(self, key: str, what: str, value) -> None:
        """One queued command, at the simulated time of the last tick (tick thread)."""
        psm, now = self.psms[key][1], self.sim_t
        if what == "move_cp":
            psm.move_cp(value, now)
        elif what == "servo_cp":
            psm.servo_cp(value, now)
        elif what == "jaw/move_jp":
            psm.jaw_move_jp(value, now)
        elif what == "jaw/servo_jp":
            psm.jaw_servo_jp(value, now)
        elif what == "hold":
            psm.hold(now)
        elif what == "state_command":
            psm.state_command(value, now)
        elif what == "inject":
            psm.inject(value, now)
            self.log(f"dvrk-sim: injected {value} on {key} at t = {now:.3f} s")

    def _apply_inbox(self) -> None:
        """Every command queued since the last tick, in arrival order, each arm's events published
        after its own command (tick thread)."""
        while True:
            try:
                key, what, value = self.inbox.get_nowait()
            except queue.Empty:
                return
            self._apply(key, what, value)
            self._flush(key)

    def _find(self, arm: str) -> str | None:
        for key, (ns, _psm) in self.psms.items():
            if arm in (key.lower(), ns.strip("/").lower()):
                return key
        return None

    def _on_inject(self, msg) -> None:
        try:
            arm, kind = parse_inject(msg.data)
        except ValueError as exc:
            self.log(f"dvrk-sim: {exc}")
            return
        key = self._find(arm)
        if key is None:
            self.log(f"dvrk-sim: inject {msg.data!r}: no arm {arm!r} ({', '.join(self.psms)})")
            return
        self.inbox.put((key, "inject", kind))

    def _on_move_command(self, psm) -> None:
        """Fires ``ARM:KIND@N`` triggers (tick thread)."""
        for trig in self.triggers:
            key = self._find(trig.arm)
            if not trig.fired and trig.at_command is not None and key is not None and self.psms[key][1] is psm and psm.move_commands == trig.at_command:
                trig.fired = True
                psm.inject(trig.kind, self.sim_t)
                self.log(f"dvrk-sim: {trig.kind} on {key} at its move command {trig.at_command}")

    # -- publishing ------------------------------------------------------------------------
    def _time_msg(self, t_s: float):
        """The middleware's time message of ``t_s`` (ROS 1: rospy.Time)."""
        return self.rospy.Time.from_sec(t_s)

    def _stamp(self, msg, t: float | None = None):
        msg.header.stamp = self._time_msg(self.sim_t if t is None else t)
        return msg

    def _flush(self, key: str) -> None:
        """Publish the events of one arm's outbox (tick thread)."""
        _ns, psm = self.psms[key]
        pubs = self.pubs[key]
        for topic, value in psm.outbox:
            if topic == "operating_state":
                msg = self._stamp(self.m["OperatingState"](), 0.0 if psm.unstamped else None)
                msg.state, msg.is_homed, msg.is_busy = psm.state.value, psm.is_homed, psm.is_busy
                pubs["operating_state"].publish(msg)
            elif topic == "goal_reached":
                pubs["goal_reached"].publish(self.m["Bool"](data=bool(value)))
            else:
                pubs[topic].publish(self.m["String"](data=str(value)))
        psm.outbox.clear()

    def _publish_state(self, key: str) -> None:
        """One arm's state topics: live, or the snapshot a ``replay`` froze (with its old stamp)."""
        _ns, psm = self.psms[key]
        if not psm.publishing:
            return
        st = psm.frozen or psm.snapshot(self.sim_t)
        pubs, cp, js, t = self.pubs[key], self.m["cp"], self.m["js"], st["t"]
        pubs["measured_cp"].publish(convert.fill_pose(self._stamp(cp(), t), st["pose"]))
        pubs["setpoint_cp"].publish(convert.fill_pose(self._stamp(cp(), t), st["setpoint"]))
        pubs["measured_js"].publish(self._stamp(js(position=st["q"]), t))
        pubs["setpoint_js"].publish(self._stamp(js(position=st["q_setpoint"]), t))
        pubs["jaw/measured_js"].publish(self._stamp(js(position=[st["jaw"]]), t))
        pubs["jaw/setpoint_js"].publish(self._stamp(js(position=[st["jaw_setpoint"]]), t))

    def _publish_clock(self) -> None:
        self.clock_pub.publish(self.Clock(clock=self._time_msg(self.sim_t)))

    # -- loops ---------------------------------------------------------------------------------
    def _tick(self) -> None:
        """Apply the queued commands, advance simulated time and the arms, publish."""
        self._apply_inbox()
        self.sim_t += self.rate * self.period
        self.ticks += 1
        for trig in self.triggers:
            key = self._find(trig.arm)
            if not trig.fired and trig.after_s is not None and key is not None and self.sim_t >= trig.after_s:
                trig.fired = True
                self.psms[key][1].inject(trig.kind, self.sim_t)
                self.log(f"dvrk-sim: {trig.kind} on {key} at t = {self.sim_t:.3f} s")
        for key, (_ns, psm) in self.psms.items():
            psm.tick(self.sim_t)
            self._flush(key)
            self._publish_state(key)
        self._publish_clock()
        if self.cameras is not None:
            self.cameras.set_time(self.sim_t)
            for key, (_ns, psm) in self.psms.items():
                if key in self.cameras.arms:
                    self.cameras.set_tip(key, psm.pose)

    def run(self, duration_s: float | None = None) -> None:
        """Tick until :meth:`stop` (or ``duration_s`` of wall time)."""
        t_end = None if duration_s is None else time.monotonic() + duration_s
        pacer = WallPacer(self.period, self._stop.wait)
        try:
            while not self._stop.is_set():
                self.tick_gaps.tick(time.monotonic())
                self._tick()
                if t_end is not None and time.monotonic() > t_end:
                    break
                pacer.wait()
        finally:
            self._stop.set()

    def stop(self) -> None:
        self._stop.set()

    def shutdown(self) -> None:
        """Take the simulated time and truth off the master; write the truth file."""
        try:
            if self.rospy.has_param("/use_sim_time"):
                self.rospy.delete_param("/use_sim_time")
            if self.rospy.has_param(NS):
                self.rospy.delete_param(NS)
        except Exception:  # noqa: BLE001 - the master may be gone already
            pass
        if self.cameras is not None:
            self.cameras.stop()  # writes its part of the truth file
        if self.truth_out is not None:
            doc = json.loads(self.truth_out.read_text()) if self.cameras is not None and self.truth_out.is_file() else {}
            arms = {k: {"move_commands": p.move_commands, "state": p.state.value} for k, (_ns, p) in self.psms.items()}
            doc.update({"sim_time_s": self.sim_t, "ticks": self.ticks, "tick_gaps": self.tick_gaps.summary(), "arms": arms})
            self.truth_out.write_text(json.dumps(doc, indent=1))
        self.rospy.signal_shutdown("dvrk-sim stopped")


class TickGaps:
    """Wall time between the starts of consecutive ticks (s): the publisher's side of a stale state."""

    LATE_S = 0.05
    """A gap longer than this is counted (the dVRK backend's default watchdog limit)."""

    def __init__(self) -> None:
        self.last_s: float | None = None
        self.max_s = 0.0
        self.late = 0

    def tick(self, now_s: float) -> None:
        if self.last_s is not None:
            gap = now_s - self.last_s
            self.max_s = max(self.max_s, gap)
            self.late += gap > self.LATE_S
        self.last_s = now_s

    def summary(self) -> dict:
        return {"max_s": round(self.max_s, 4), "over_s": self.LATE_S, "over": self.late}


class _SendTimeout:
    """rospy ``SubscribeListener`` of one publisher: a new subscriber's socket gets a send timeout
    of :data:`SEND_TIMEOUT_S`, so that a synchronous publish to a subscriber that stopped reading
    fails (rospy then drops that connection) instead of blocking the tick for good."""

    publisher = None

    def peer_subscribe(self, topic_name, topic_publish, peer_publish) -> None:
        impl = getattr(self.publisher, "impl", None)
        for conn in getattr(impl, "connections", None) or []:
            sock = getattr(conn, "socket", None)
            if sock is not None and sock.gettimeout() is None:
                sock.settimeout(SEND_TIMEOUT_S)

    def peer_unsubscribe(self, topic_name, num_peers) -> None:
        pass
