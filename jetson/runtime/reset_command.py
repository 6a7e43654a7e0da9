"""``clmr reset``: the operator's reset of a latched e-stop, from the robot's own computer.

    clmr reset                          # the running runtime (its control socket)
    clmr reset --port /dev/clmr-mega    # that port's runtime, or the Mega itself when none holds it

A reset is its own act (PROTOCOL.md 6): it clears the Mega's latch only once the e-stop input has
been closed for 100 ms, and it never arms: the robot stays disarmed until an arm request made
after it. Through a runtime, the request goes over the runtime's local control socket
(:mod:`jetson.runtime.mcu_link.control_socket`: its file permissions decide who is an operator) and is
logged there with its time and the requester's uid and pid. With ``--port`` and no runtime
listening for that port, the tool opens the port itself (an on-blocks session that never arms)
and sends the RESET edge. Exit status: 0 reset, 1 refused or failed (the reason is printed),
2 usage (no runtime found and no ``--port``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from jetson.config import ConfigError
from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.mcu_link.control_socket import ask, control_dir, control_socket_path
from protocol import Status

EXIT_RESET, EXIT_REFUSED, EXIT_USAGE = 0, 1, 2
ANSWER_TIMEOUT_S = 3.0  # the runtime's reset: RESET Commands and the Mega's answer (a few feedbacks)
SERVICE_DIR = Path("/run/clmr")  # the systemd unit's (jetson/deploy/clmr.service: RuntimeDirectory)


def socket_folders() -> list[Path]:
    """Where runtimes' control sockets are: this user's folder, and the service's."""
    return list(dict.fromkeys([control_dir(), SERVICE_DIR]))


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", default=None, help="the Mega's port: its runtime's socket, or the port itself "
                   "when no runtime holds it")
    p.add_argument("--config", type=Path, default=None,
                   help="robot.toml (link settings, [loop] control_socket)")
    p.add_argument("--socket", type=Path, default=None, help="a runtime's control socket (default: found)")


def _listening(path: Path) -> bool:
    try:
        ask(path, "status", timeout_s=0.5)
        return True
    except OSError:
        return False


def find_socket(args: argparse.Namespace, setting: str) -> Path | None:
    """The control socket to use: ``--socket``, ``--port``'s, or the only runtime listening here."""
    if args.socket is not None:
        return args.socket
    if args.port is not None:
        path = control_socket_path(setting, args.port)
        return path if path is not None and _listening(path) else None
    found = [p for folder in socket_folders() if folder.is_dir() for p in sorted(folder.glob("*.sock"))]
    live = [p for p in found if _listening(p)]
    if len(live) > 1:
        raise SystemExit(_usage(f"several runtimes listen ({', '.join(str(p) for p in live)}): "
                                "give --port or --socket"))
    return live[0] if live else None


def _usage(text: str) -> int:
    print(f"clmr reset: {text}", file=sys.stderr)
    return EXIT_USAGE


def via_runtime(path: Path) -> int:
    """Ask the runtime; wait for the Mega's answer in its list of resets."""
    try:
        before = ask(path, "status")
        reply = ask(path, "reset")
    except OSError as exc:
        print(f"clmr reset: the runtime's control socket {path}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_REFUSED
    if not reply.get("accepted"):
        print(f"clmr reset: refused by the runtime: {reply.get('why') or 'no reason given'} "
              f"(mode {reply.get('mode')}, {reply.get('reason')})", file=sys.stderr)
        return EXIT_REFUSED
    seen = before.get("resets_total", 0)
    deadline = time.monotonic() + ANSWER_TIMEOUT_S
    while time.monotonic() < deadline:
        time.sleep(0.05)
        try:
            status = ask(path, "status")
        except OSError:
            break
        if status.get("resets_total", 0) > seen:
            last = status["resets"][-1]
            if last.get("mode") == "done":
                print("clmr reset: e-stop reset; the robot stays disarmed until an arm request")
                return EXIT_RESET
            print(f"clmr reset: refused by the Mega: {last.get('reason')}", file=sys.stderr)
            return EXIT_REFUSED
    print(f"clmr reset: no answer from the Mega within {ANSWER_TIMEOUT_S:g} s", file=sys.stderr)
    return EXIT_REFUSED


def via_port(port: str, config: Path | None) -> int:
    """No runtime for this port: an on-blocks session on it (never arms) sends the RESET edge."""
    from jetson.bringup.session import Session, SessionError

    try:
        cfg = load_robot_config(config)
        with Session(port, cfg, max_duty=0.01, log=lambda m: print(m, file=sys.stderr)) as s:
            latest = s.latest
            assert latest is not None  # the session starts on a Feedback
            if not latest.status & Status.ESTOP:
                print("clmr reset: the Mega reports no latched e-stop: nothing to reset")
                return EXIT_RESET
            s.reset()
    except ConfigError as exc:
        return _usage(f"config error: {exc}")
    except SessionError as exc:
        print(f"clmr reset: {port}: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    print(f"clmr reset: e-stop reset on {port}; the robot stays disarmed until an arm request")
    return EXIT_RESET


def main(args: argparse.Namespace) -> int:
    try:
        setting = load_robot_config(args.config).runtime.loop.control_socket
    except ConfigError as exc:
        return _usage(f"config error: {exc}")
    path = find_socket(args, setting)
    if path is not None:
        return via_runtime(path)
    if args.port is None:
        where = " or ".join(str(f) for f in socket_folders())
        return _usage(f"no runtime listens in {where}: give --port to reset the Mega directly")
    return via_port(args.port, args.config)
