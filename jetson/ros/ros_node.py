"""The ROS 1 node's two halves: ``/cmd_vel`` and the operator's topics in, odometry and status out.

In (rospy's callback threads -> :class:`~jetson.runtime.nav.nav_input.NavInput`, thread-safe):

* ``/cmd_vel`` (geometry_msgs/Twist): ``linear.x`` the speed, ``angular.z`` the yaw rate, or the
  steering angle with ``~cmd_angle_instead_rotvel`` (TEB's convention of that name); mapped by
  :func:`jetson.runtime.nav.nav_mapping.twist_command`; none for ``~cmd_timeout_s``: a stop;
* ``~estop``, ``~disarm``, ``~reset``, ``~arm`` (std_msgs/Empty, i.e. ``/clmr/arm``...): the
  operator's requests (topics: this ROS install has no std_srvs). ROS is a remote source
  (:mod:`jetson.runtime.control_loop.arming`): it may always stop and disarm; it may arm or reset only with
  ``[reference] remote_arm`` / ``remote_reset`` (the ``--config`` file), and never clears a
  stop issued by the terminal, the control socket or the Mega.

Out (a publisher thread, fed through a bounded queue: the loop never waits for ROS; when the queue
is full the oldest record is dropped and counted):

* ``/odom`` (nav_msgs/Odometry, ``~odom_frame`` -> ``~base_frame``; covariances of
  :mod:`jetson.runtime.nav.nav_odometry`), stamped with the measurement's time; the same transform on
  tf (tf2_ros.TransformBroadcaster) unless ``~publish_tf`` is false;
* ``/joint_states`` (sensor_msgs/JointState): the steering joint ``~steering_joint``, position
  = steering angle, velocity = steering rate (stamped; robot_state_publisher turns it into tf);
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) at ``~diagnostics_hz``: one status "clmr:
  runtime" (:func:`jetson.runtime.nav.nav_status.diagnostic`: link, supervisor mode and trip reason,
  loop timing, the input's and the publisher's counters).

Times: the runtime's are host monotonic; a stamp is that time on the wall clock (ROS time).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from types import ModuleType
from typing import Any

from jetson.ros.ros_settings import RosConfig, ros_config
from jetson.ros.rospy_import import INSTALL_HINT, import_rospy
from jetson.runtime.control_loop.cycle import CycleRecord
from jetson.runtime.logs.robot_urdf import robot_urdf
from jetson.runtime.nav.nav_input import NavInput, register
from jetson.runtime.nav.nav_mapping import OPERATOR_KEYS, Rejected, twist_command
from jetson.runtime.nav.nav_odometry import Odometry, OdometryTrack
from jetson.runtime.nav.nav_stamps import split_ns, wall_ns
from jetson.runtime.nav.nav_status import LoopWindow, NavStatus, diagnostic
from jetson.runtime.nav.pose_fix_input import POSE_FIX_TOPIC, HostFix, PoseFixQueue, pose_fix_from_ros

NODE_NAME = "clmr"
GIL_SWITCH_S = 0.001  # the loop waits at most this long for the GIL held by a ROS thread (default 5 ms)
CLOSE_JOIN_S = 2.0  # the publisher thread's time to stop at the run's end
THREADS_BELOW_LOOP = 2  # the ROS threads' SCHED_FIFO priority under the loop's (the SIL device sits at -1)


class RosUnavailable(RuntimeError):
    """rospy is not installed, or no ROS master answers: one line for the user."""


def ros_time(rospy: ModuleType, ns: int) -> Any:
    """A time in ns (Unix: ROS time without /use_sim_time) as a ``rospy.Time``."""
    return rospy.Time(*split_ns(ns))


def start_node(ros_args: list[str], name: str = NODE_NAME) -> tuple[ModuleType, RosConfig]:
    """rospy initialised as node ``name`` with ``ros_args`` (``name:=value`` remappings and
    ``_param:=value`` private parameters); its validated parameters. RosUnavailable, ConfigError."""
    rospy = import_rospy()
    if rospy is None:
        raise RosUnavailable(INSTALL_HINT)
    import rosgraph

    if not rosgraph.is_master_online():
        raise RosUnavailable(f"no ROS master answers at {rosgraph.get_master_uri()} (start roscore, or set "
                             "ROS_MASTER_URI)")
    rospy.init_node(name, argv=[name, *ros_args], disable_signals=True)  # Ctrl-C and SIGTERM: the runtime's
    sys.setswitchinterval(GIL_SWITCH_S)
    return rospy, ros_config(rospy.get_param)


def register_input(rospy: ModuleType, params: RosConfig) -> None:
    """``[reference] source = "ros"`` builds a :class:`RosNavInput` for the runtime (and puts the
    process's other threads just below the loop's priority: :func:`below_the_loop`)."""
    def build(cfg: Any, log: Callable[[str], None]) -> RosNavInput:
        nav = RosNavInput(rospy, params, cfg.robot.L, cfg.robot.delta_max, log)
        # the robot's model for RViz, robot_state_publisher and Foxglove: the parameter, and latched
        urdf = robot_urdf(cfg.robot, cfg.motors.wheel_radius_m)
        rospy.set_param("robot_description", urdf)
        nav.publish_description(urdf)
        for problem in below_the_loop(cfg.runtime.loop.realtime_priority):
            log(f"runtime: ros threads: {problem}")
        return nav

    register("ros", build)


def below_the_loop(loop_priority: int) -> list[str]:
    """SCHED_FIFO at ``loop_priority - THREADS_BELOW_LOOP`` for every thread of this process but the
    main one (the loop's): rospy's, the publisher thread. They share the GIL with the loop; at normal
    priority a busy CPU can preempt one while it holds the GIL, and the loop would wait that long
    (a priority inversion). Threads rospy starts later inherit the priority. Nothing when the loop
    itself runs without SCHED_FIFO; what is not permitted is returned, never raised."""
    if loop_priority <= 0:
        return []
    prio = max(1, loop_priority - THREADS_BELOW_LOOP)
    problems = set()
    for t in threading.enumerate():
        if t is threading.main_thread() or t.native_id is None:
            continue
        try:
            os.sched_setscheduler(t.native_id, os.SCHED_FIFO, os.sched_param(prio))
        except (AttributeError, OSError) as exc:
            problems.add(f"SCHED_FIFO {prio}: {exc}")
    return sorted(problems)


class RosNavInput(NavInput):
    """The runtime's navigation input on ROS topics (see the module doc)."""

    name = "ros"

    def __init__(self, rospy: ModuleType, params: RosConfig, wheelbase: float, steer_limit: float,
                 log: Callable[[str], None] = print, *, publisher_thread: bool = True,
                 close_join_s: float = CLOSE_JOIN_S):
        """``publisher_thread`` False: nothing publishes on its own (:meth:`publish_pending` does:
        a test's, or a caller's own thread); ``close_join_s``: how long :meth:`close` waits for it."""
        super().__init__(params.cmd_timeout_s, steer_limit, log)
        import tf2_ros
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped, Twist
        from nav_msgs.msg import Odometry as OdometryMsg
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Empty

        self.rospy, self.params, self.L = rospy, params, wheelbase
        self._odometry = OdometryTrack(wheelbase)
        self._every_s = 1.0 / params.publish_hz
        self._diag_every_ns = int(1e9 / params.diagnostics_hz)
        self._next_t = 0.0
        self._next_diag_ns = 0
        self._queue: deque[tuple[CycleRecord, NavStatus]] = deque(maxlen=params.queue)
        self.dropped = 0
        self.published = 0
        self.publish_errors = 0
        self._window = LoopWindow()  # the loop's worst cycle between two queued records (loop thread)
        self._diag_window = LoopWindow()  # and between two /diagnostics (publisher thread)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.pub_odom = rospy.Publisher("odom", OdometryMsg, queue_size=10)
        self.pub_joint = rospy.Publisher("joint_states", JointState, queue_size=10)
        self.pub_diag = rospy.Publisher("diagnostics", DiagnosticArray, queue_size=10)
        self.tf = tf2_ros.TransformBroadcaster() if params.publish_tf else None
        self._subs = [rospy.Subscriber("cmd_vel", Twist, self._on_cmd_vel, queue_size=1),
                      rospy.Subscriber(POSE_FIX_TOPIC, PoseWithCovarianceStamped, self._on_pose_fix,
                                       queue_size=5)]
        self._pose_fixes = PoseFixQueue()
        for request in OPERATOR_KEYS:  # ~estop, ~disarm, ~reset, ~arm (arm and reset as the config allows)
            self._subs.append(rospy.Subscriber(f"~{request}", Empty, self._on_request, callback_args=request,
                                               queue_size=5))
        self._close_join_s = close_join_s
        self._thread = threading.Thread(target=self._publish_loop, name="ros-publisher", daemon=True)
        if publisher_thread:
            self._thread.start()

    # -- in: rospy's threads ------------------------------------------------------------------------

    def _on_cmd_vel(self, msg: Any) -> None:
        try:
            cmd = twist_command(msg.linear.x, msg.angular.z, self.L, self.params.cmd_angle_instead_rotvel)
        except Rejected as exc:
            self.reject(exc)
            return
        self.submit(cmd)

    def _on_request(self, msg: Any, request: str) -> None:
        self.request(request)

    def _on_pose_fix(self, msg: Any) -> None:
        """A /clmr/pose_fix (PoseWithCovarianceStamped, in the odom frame) for the pose filter."""
        try:
            self._pose_fixes.put(pose_fix_from_ros(msg))
        except Rejected as exc:
            self.reject(exc)

    def take_pose_fixes(self) -> list[HostFix]:
        return self._pose_fixes.take()

    def publish_description(self, urdf: str) -> None:
        """The robot's URDF on ``robot_description`` (std_msgs/String, latched: late subscribers get it)."""
        from std_msgs.msg import String

        self.pub_description = self.rospy.Publisher("robot_description", String, queue_size=1, latch=True)
        self.pub_description.publish(String(data=urdf))

    # -- out: the loop hands records over, the publisher thread publishes ---------------------------

    def offer(self, rec: CycleRecord, status: Callable[[], NavStatus]) -> None:
        self._window.add(rec.period_error_us, rec.compute_us)
        if rec.t < self._next_t:
            return
        self._next_t = rec.t + self._every_s
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1  # the deque drops the oldest
        self._queue.append((rec, self._window.into(status())))
        self._wake.set()

    @property
    def pending(self) -> int:
        """Records offered and not yet published."""
        return len(self._queue)

    def publish_pending(self, now_ns: int | None = None) -> None:
        """Publish every queued record, oldest first (``now_ns``: the monotonic time the
        /diagnostics rate is kept by; None: now)."""
        while True:
            try:
                rec, st = self._queue.popleft()
            except IndexError:
                return
            self._publish_safely(rec, st, now_ns)

    def _publish_loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.2)
            self._wake.clear()
            self.publish_pending()

    def _publish_safely(self, rec: CycleRecord, st: NavStatus, now_ns: int | None = None) -> None:
        """:meth:`_publish`, a failure counted (``publish_errors``) and logged at a bounded rate."""
        try:
            self._publish(rec, st, now_ns)
        except Exception as exc:  # noqa: BLE001 - a publishing failure must not end the node's output
            self.publish_errors += 1
            self.output_failed("publish", f"not published: {type(exc).__name__}: {exc}")

    def _publish(self, rec: CycleRecord, st: NavStatus, now_ns: int | None = None) -> None:
        odo = self._odometry.sample(st.stamp_ns, rec.x, rec.y, rec.theta, rec.v, rec.delta, rec.omega,
                                     (rec.var_x, rec.var_y, rec.var_theta))
        if odo is not None and st.stamp_ns:
            stamp = ros_time(self.rospy, wall_ns(st.stamp_ns))
            self.pub_odom.publish(self.odometry_msg(odo, stamp))
            if self.tf is not None:
                self.tf.sendTransform(self.transform_msg(odo, stamp))
            self.pub_joint.publish(self.joint_msg(odo, stamp))
            self.published += 1
        self._diag_window.add(st.period_error_max_us, st.compute_max_us)
        now = time.monotonic_ns() if now_ns is None else now_ns
        if now >= self._next_diag_ns:
            self._next_diag_ns = now + self._diag_every_ns
            st = self._diag_window.into(st)  # the worst cycle since the last /diagnostics
            self.pub_diag.publish(self.diagnostics_msg(st, ros_time(self.rospy, wall_ns(now))))

    # -- messages -----------------------------------------------------------------------------------

    def odometry_msg(self, odo: Odometry, stamp: Any) -> Any:
        from nav_msgs.msg import Odometry as OdometryMsg

        m = OdometryMsg()
        m.header.stamp, m.header.frame_id = stamp, self.params.odom_frame
        m.child_frame_id = self.params.base_frame
        p = m.pose.pose
        p.position.x, p.position.y = odo.x, odo.y
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = odo.quaternion
        m.pose.covariance = list(odo.pose_covariance)
        m.twist.twist.linear.x, m.twist.twist.angular.z = odo.v, odo.yaw_rate
        m.twist.covariance = list(odo.twist_covariance)
        return m

    def transform_msg(self, odo: Odometry, stamp: Any) -> Any:
        from geometry_msgs.msg import TransformStamped

        t = TransformStamped()
        t.header.stamp, t.header.frame_id = stamp, self.params.odom_frame
        t.child_frame_id = self.params.base_frame
        t.transform.translation.x, t.transform.translation.y = odo.x, odo.y
        r = t.transform.rotation
        r.x, r.y, r.z, r.w = odo.quaternion
        return t

    def joint_msg(self, odo: Odometry, stamp: Any) -> Any:
        from sensor_msgs.msg import JointState

        j = JointState()
        j.header.stamp = stamp
        j.name, j.position, j.velocity = [self.params.steering_joint], [odo.delta], [odo.omega]
        return j

    def diagnostics_msg(self, st: NavStatus, stamp: Any) -> Any:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        level, message, values = diagnostic(st)
        c = self.counters()
        values = values + [("timeouts", str(c["timeouts"])), ("publish_dropped", str(c["publish_dropped"])),
                           ("published", str(c["published"])), ("publish_errors", str(c["publish_errors"]))]
        status = DiagnosticStatus(level=level, name=f"{NODE_NAME}: runtime", message=message,
                                  hardware_id=NODE_NAME, values=[KeyValue(k, v) for k, v in values])
        a = DiagnosticArray()
        a.header.stamp = stamp
        a.status = [status]
        return a

    def describe(self) -> str:
        conv = "steering angle" if self.params.cmd_angle_instead_rotvel else "yaw rate"
        return (f"ROS /cmd_vel (angular.z = {conv}); /odom, tf {self.params.odom_frame} -> "
                f"{self.params.base_frame}, /joint_states, /diagnostics")

    def arm_hint(self) -> str:
        return f"an std_msgs/Empty on {self.rospy.resolve_name('~arm')}"

    def counters(self) -> dict[str, Any]:
        out = super().counters()
        out.update(published=self.published, publish_dropped=self.dropped, publish_errors=self.publish_errors)
        return out

    def close(self) -> None:
        """Stop the thread, publish what is still queued (the last status included), unsubscribe.

        Never raises: a thread that does not stop in time keeps its queue (it may still be popping
        it: nothing is published from here), a failure to publish or to unsubscribe is counted."""
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(self._close_join_s)
        if not self._thread.is_alive():
            self.publish_pending()
        for sub in self._subs:
            try:
                sub.unregister()
            except Exception as exc:  # noqa: BLE001 - rospy shutting down: the run's summary comes first
                self.output_failed("unsubscribe", f"{type(exc).__name__}: {exc}")

