"""A stand-in for TEB, run as its own rospy process: a cmd_vel stream, and what the node answers.

    python3 ros_probe.py --speed 0.5 --steer 0.197 --drive 8 --after 2 --out probe.json

Waits for the node's /odom (with ``--armed`` also for /diagnostics to report ``armed``; with
``--arm`` it then sends /clmr/arm and waits for /diagnostics to report ``armed``), publishes a
TEB-like cmd_vel stream at 10 Hz in the steering-angle convention (``angular.z`` = steering
angle; the speed ramps up over 1 s, as TEB's acceleration limit does), stops it, keeps listening
``--after`` seconds, then (``--request``) sends an operator's request on the node's topic and
listens 1.5 s more, and writes every /odom, /sil/true_pose, /diagnostics, /joint_states and /tf
message it received (stamps in seconds) with the times it stopped the stream and sent the request
(and, with ``--arm``, sent the arm request and saw it armed). With ``--fix-sigma S`` it also
republishes each /sil/true_pose as a pose fix on /clmr/pose_fix (PoseWithCovarianceStamped, its
stamp kept, variance S^2 on x and y): a mocap through ROS.
Runs on the system's Python with Debian's rospy (it imports nothing of the checkout).
"""

from __future__ import annotations

import argparse
import json
import threading
import time

import rospy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty
from tf2_msgs.msg import TFMessage

RATE_HZ = 10.0
RAMP_S = 1.0
REQUEST_WAIT_S = 1.5


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--speed", type=float, required=True)
    p.add_argument("--steer", type=float, required=True)
    p.add_argument("--drive", type=float, required=True)
    p.add_argument("--after", type=float, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--request", default="", help="then this operator's request (/clmr/arm, disarm, estop)")
    p.add_argument("--wait", type=float, default=30.0, help="longest wait for the node's /odom")
    p.add_argument("--arm", action="store_true", help="first arm the node (/clmr/arm) and wait for 'armed'")
    p.add_argument("--armed", action="store_true", help="first wait for the node to report 'armed' (one that "
                   "arms by itself, e.g. clmr sil after its steering homing)")
    p.add_argument("--fix-sigma", type=float, default=0.0, help="republish the truth on /clmr/pose_fix")
    a = p.parse_args()
    rospy.init_node("teb_probe", disable_signals=True)
    lock = threading.Lock()
    got = {"odom": [], "truth": [], "diagnostics": [], "joints": [], "tf": []}

    def on_odom(m: Odometry) -> None:
        with lock:
            got["odom"].append([m.header.stamp.to_sec(), m.pose.pose.position.x, m.pose.pose.position.y,
                                m.twist.twist.linear.x, m.header.frame_id, m.child_frame_id,
                                m.pose.covariance[0]])

    fixes = (rospy.Publisher("/clmr/pose_fix", PoseWithCovarianceStamped, queue_size=10) if a.fix_sigma
             else None)

    def on_truth(m: PoseStamped) -> None:
        if fixes is not None:
            f = PoseWithCovarianceStamped()
            f.header = m.header
            f.pose.pose = m.pose
            cov = [0.0] * 36
            cov[0] = cov[7] = a.fix_sigma ** 2
            cov[35] = 1e-4
            f.pose.covariance = cov
            fixes.publish(f)
        with lock:
            got["truth"].append([m.header.stamp.to_sec(), m.pose.position.x, m.pose.position.y])

    def on_diag(m: DiagnosticArray) -> None:
        with lock:
            for s in m.status:
                values = {kv.key: kv.value for kv in s.values}
                got["diagnostics"].append({"t": time.time(), "level": int(s.level), "name": s.name,
                                           "message": s.message, "values": values})

    def on_joints(m: JointState) -> None:
        with lock:
            got["joints"].append([m.header.stamp.to_sec(), list(m.name), list(m.position), list(m.velocity)])

    def on_tf(m: TFMessage) -> None:
        with lock:
            for t in m.transforms:
                got["tf"].append([t.header.stamp.to_sec(), t.header.frame_id, t.child_frame_id,
                                  t.transform.translation.x, t.transform.translation.y])

    rospy.Subscriber("/joint_states", JointState, on_joints, queue_size=100)
    rospy.Subscriber("/tf", TFMessage, on_tf, queue_size=100)
    rospy.Subscriber("/odom", Odometry, on_odom, queue_size=100)
    rospy.Subscriber("/sil/true_pose", PoseStamped, on_truth, queue_size=100)
    rospy.Subscriber("/diagnostics", DiagnosticArray, on_diag, queue_size=100)
    pub = rospy.Publisher("/cmd_vel", Twist, queue_size=10)
    req = rospy.Publisher(f"/clmr/{a.request}", Empty, queue_size=1) if a.request else None
    arm = rospy.Publisher("/clmr/arm", Empty, queue_size=1) if a.arm else None
    deadline = time.time() + a.wait
    def ready() -> bool:  # the node answers and hears us (with --arm: reports its mode already)
        with lock:
            connected = any(d["values"].get("mode") not in (None, "disconnected") for d in got["diagnostics"])
            heard = bool(got["odom"]) and (arm is None or connected)  # --arm: once its link is up
            if a.armed:
                heard = heard and any(d["values"].get("mode") == "armed" for d in got["diagnostics"])
        return heard and pub.get_num_connections() > 0 and (arm is None or arm.get_num_connections() > 0)

    while time.time() < deadline and not ready():
        time.sleep(0.05)  # the readiness poll period
    arm_requested = armed_at = 0.0
    if arm is not None:
        arm_requested = time.time()
        arm.publish(Empty())
        while time.time() < deadline and not armed_at:
            with lock:
                modes = [d["values"].get("mode") for d in got["diagnostics"] if d["t"] > arm_requested]
            if "armed" in modes:
                armed_at = time.time()
            time.sleep(0.02)  # the poll period
    start = time.time()
    while (now := time.time()) < start + a.drive:
        m = Twist()
        m.linear.x = a.speed * min(1.0, (now - start) / RAMP_S)
        m.angular.z = a.steer
        pub.publish(m)
        time.sleep(1.0 / RATE_HZ)  # paces the stream at RATE_HZ
    stopped = time.time()
    time.sleep(a.after)  # the quiet time after the stream (the point)
    requested = time.time()
    if req is not None:
        req.publish(Empty())
        time.sleep(REQUEST_WAIT_S)  # the request's answer time
    with lock:
        out = dict(got, started=start, stopped=stopped, requested=requested, arm_requested=arm_requested,
                   armed_at=armed_at, robot_description=rospy.get_param("/robot_description", ""))
    with open(a.out, "w") as fh:
        json.dump(out, fh)
    rospy.signal_shutdown("probe done")


if __name__ == "__main__":
    main()
