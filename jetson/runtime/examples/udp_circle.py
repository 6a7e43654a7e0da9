"""Drive a circle through the runtime's UDP navigation input and print the odometry it answers with.

    clmr run --port /dev/clmr-mega --udp 47800          # or: clmr sil --udp 47800
    python udp_circle.py --port 47800 --radius 1.0 --speed 0.4 --seconds 10

Arms the robot (``{"arm": true, "t": <Unix time>}``, stamped so that the runtime can reject a
replay; the runtime must allow it: ``[reference] remote_arm = true``; repeated until the status says
``armed``; it gives up at once
when the status reports an e-stop or a latched trip issued while it waits: an operator's stop is
never cleared by the client's retries), sends an
AckermannDrive-style command ``{"speed": v, "steering_angle": atan(L / R)}`` at 20 Hz, prints each
reply's odometry and mode, then sends ``{"stop": true}`` and ``{"disarm": true}`` and prints the last
reply as one JSON line (``final: {...}``). Standard library only: copy it to the navigation
computer as it is. Ctrl-C stops the robot the same way.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time

SEND_HZ = 20.0
ARM_EVERY_S = 0.5


class Client:
    """The runtime's UDP input: commands out, replies (odometry + status) in."""

    def __init__(self, host: str, port: int):
        self.to = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.last: dict = {}

    def send(self, obj: dict) -> None:
        self.sock.sendto(json.dumps(obj).encode(), self.to)

    def replies(self) -> list:
        out = []
        while True:
            try:
                out.append(json.loads(self.sock.recv(4096)))
            except (BlockingIOError, InterruptedError):
                break
        if out:
            self.last = out[-1]
        return out

    def mode(self) -> str:
        return (self.last.get("status") or {}).get("mode", "")

    def stopped_by_operator(self) -> str:
        """Why arming must not be retried ('' if it may): an e-stop or a latched trip stands."""
        st = self.last.get("status") or {}
        if st.get("mode") == "estop" or st.get("latched"):
            return f"{st.get('mode')}: {st.get('reason')}"
        return ""


def show(reply: dict) -> None:
    o, s = reply.get("odom"), reply.get("status") or {}
    if o is None:
        print(f"odom: none (link down) mode={s.get('mode')}", flush=True)
        return
    print(f"t={o['t']:7.2f} x={o['x']:+.3f} y={o['y']:+.3f} theta={o['theta']:+.3f} v={o['v']:+.3f} "
          f"delta={o['delta']:+.3f} mode={s.get('mode')} {s.get('reference') or ''}", flush=True)


def main(argv: list | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=47800)
    p.add_argument("--radius", type=float, default=1.0, help="m (negative: clockwise)")
    p.add_argument("--speed", type=float, default=0.4, help="m/s")
    p.add_argument("--seconds", type=float, default=10.0, help="how long to drive")
    p.add_argument("--wheelbase", type=float, default=0.2, help="m (robot.L of robot.toml)")
    p.add_argument("--arm-timeout", type=float, default=15.0, help="give up when not armed after this long")
    a = p.parse_args(argv)
    if not math.isfinite(a.radius) or a.radius == 0:
        p.error(f"--radius {a.radius:g}: a circle needs a finite, non-zero radius")
    c = Client(a.host, a.port)
    steer = math.atan(a.wheelbase / a.radius)
    try:
        deadline = time.monotonic() + a.arm_timeout
        seen_clear = False  # a status without a stop since the first arm request
        while c.mode() != "armed":
            if time.monotonic() > deadline:
                why = c.mode() or "no reply"
                print(f"not armed after {a.arm_timeout:g} s (mode: {why})", file=sys.stderr)
                return 1
            c.send({"arm": True, "t": time.time()})  # stamped: the runtime rejects a replay
            time.sleep(ARM_EVERY_S)
            c.replies()
            why = c.stopped_by_operator()
            if why and seen_clear:  # stopped while we wait: never cleared by our retries
                print(f"not armed: {why} (an operator's stop: run again once it is cleared)", file=sys.stderr)
                return 1
            seen_clear = seen_clear or (bool(c.last) and not why)
        end = time.monotonic() + a.seconds
        while time.monotonic() < end:
            c.send({"speed": a.speed, "steering_angle": steer})
            for r in c.replies():
                show(r)
            time.sleep(1.0 / SEND_HZ)
    except KeyboardInterrupt:
        pass
    finally:
        c.send({"stop": True})
        time.sleep(1.0)
        c.send({"disarm": True})
        time.sleep(0.3)
        c.replies()
    print("final: " + json.dumps(c.last), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
