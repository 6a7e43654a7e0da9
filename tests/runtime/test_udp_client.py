"""The example UDP client's own rules, against a stand-in runtime: a circle needs a radius, and an
operator's e-stop issued while the client waits to arm is never cleared by its retries."""

from __future__ import annotations

import importlib.util
import json
import socket
import threading

import pytest

from tests.support.repo_paths import REPO

pytestmark = pytest.mark.timeout(30)
spec = importlib.util.spec_from_file_location("udp_circle", REPO / "jetson/runtime/examples/udp_circle.py")
udp_circle = importlib.util.module_from_spec(spec)
spec.loader.exec_module(udp_circle)


@pytest.mark.parametrize("radius", ["0", "nan"])
def test_a_circle_needs_a_finite_non_zero_radius(radius, capsys):
    with pytest.raises(SystemExit) as exc:
        udp_circle.main(["--radius", radius, "--port", "9"])
    assert exc.value.code == 2 and "non-zero radius" in capsys.readouterr().err


def test_an_estop_while_waiting_to_arm_stops_the_retries(monkeypatch, capsys):
    monkeypatch.setattr(udp_circle, "ARM_EVERY_S", 0.05)
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(3.0)
    got: list[dict] = []

    def runtime() -> None:  # arming takes a while; the operator e-stops after the third request
        try:
            while True:
                data, sender = server.recvfrom(4096)
                got.append(json.loads(data))
                arms = sum("arm" in m for m in got)
                mode = ("starting", "none") if arms < 3 else ("estop", "estop")
                reply = {"odom": None, "status": {"mode": mode[0], "reason": mode[1], "latched": False}}
                server.sendto(json.dumps(reply).encode(), sender)
        except OSError:
            return

    t = threading.Thread(target=runtime, daemon=True)
    t.start()
    try:
        code = udp_circle.main(["--port", str(server.getsockname()[1]), "--arm-timeout", "5"])
    finally:
        server.close()
        t.join(5)
    assert code == 1 and "not armed: estop: estop" in capsys.readouterr().err
    arms = [m for m in got if m.get("arm")]
    assert len(arms) == 3 and not any("speed" in m for m in got)  # no arm after the e-stop, no drive
