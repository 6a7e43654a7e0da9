"""The SIL device's firmware model against the firmware itself: the same random sessions through
both (`sim.device.firmware.FirmwareModel` and the C++ state machine on the host shim, run by
`firmware_tests --script`) give the same arming, status, latched faults, echoed command seq,
bridge outputs (enable, PWM ticks, direction) and Fault messages (code, detail) after every event."""

from __future__ import annotations

import dataclasses
import random
import subprocess

import pytest

import protocol as P
from sim.device.config import FirmwareParams
from sim.device.firmware import FirmwareModel, pwm_ticks
from sim.firmware_plant import ARDUINO_DIR, BUILD_DIR

pytestmark = pytest.mark.timeout(240)

POLL_US = 500  # the firmware's loop polls on this grid; host frames land 37 us off it, so no
EVENT_OFFSET_US = 37  # watchdog comparison ever falls exactly on its boundary (float vs integer)
FLAG_CHOICES = [P.CommandFlags.ENABLE] * 6 + [
    P.CommandFlags(0), P.CommandFlags(0), P.CommandFlags.BRAKE, P.CommandFlags.ENABLE | P.CommandFlags.BRAKE,
    P.CommandFlags.ESTOP, P.CommandFlags.ENABLE | P.CommandFlags.ESTOP,
    P.CommandFlags.BRAKE | P.CommandFlags.ESTOP]


def session(seed: int, events: int = 250) -> list[tuple[int, object]]:
    """(time us, message) of a random host: handshakes (some of another protocol version), Commands
    with every flag mix, stale and duplicate seqs, Configs in and out of the limits, Pings, and
    pauses long enough to trip the watchdog."""
    rng = random.Random(seed)
    seq, last_cmd, t, out = 0, 0, 0, []
    for _ in range(events):
        t = (t // POLL_US + 1 + (rng.randrange(1, 40) if rng.random() < 0.85 else rng.randrange(100, 700)))
        t = t * POLL_US + EVENT_OFFSET_US
        r = rng.random()
        if r < 0.06:
            msg = P.Hello(protocol_version=P.PROTOCOL_VERSION + (1 if rng.random() < 0.15 else 0))
        elif r < 0.12:
            msg = P.Config(watchdog_ms=rng.choice([1, 20, 100, 150, 300, 7000]),
                           feedback_period_us=rng.choice([100, 10_000, 2_000_000]),
                           pwm_hz=rng.choice([1000, 16_000, 17_777, 20_000, 24_999, 39_999, 60_000]),
                           drive_cpr=rng.choice([0, 2048]) if rng.random() < 0.2 else 2048,
                           steer_cpr=1024, telemetry_relay=rng.randrange(2))
        elif r < 0.15:
            msg = P.Ping(host_time_us=t)
        else:
            msg = P.Command(drive_duty=rng.randint(-10000, 10000), steer_duty=rng.randint(-10000, 10000),
                            flags=int(rng.choice(FLAG_CHOICES)))
            if rng.random() < 0.07:  # a duplicate or an old frame arriving late
                out.append((t, dataclasses.replace(msg, seq=(last_cmd - rng.randrange(0, 3)) & 0xFFFF)))
                continue
            last_cmd = seq
        out.append((t, dataclasses.replace(msg, seq=seq)))
        seq = (seq + 1) & 0xFFFF
    return out


def model_state(fw: FirmwareModel) -> tuple[int, ...]:
    """The model's state in the firmware's printout: armed status faults last_cmd_seq, then per
    bridge enable, high ticks, reverse (reverse compared only while driving)."""
    out, bridges = fw.outputs, []
    for units in (fw.drive_units, fw.steer_units):
        if out.brake:
            bridges += [1, 0, None]
        elif out.coast:
            bridges += [0, 0, None]
        else:
            bridges += [1, pwm_ticks(units, fw.config.pwm_hz)[0], int(units < 0)]
    return (int(fw.armed), fw.status, fw.faults, fw.last_cmd_seq, *bridges)


def firmware_script(events: list[tuple[int, object]]) -> str:
    """The firmware's stdin: polls on the loop's grid, each frame at its time, a state line before
    and after each frame."""
    lines, t_poll = [], 0
    for t, msg in events:
        while t_poll + POLL_US < t:
            t_poll += POLL_US
            lines.append(f"p {t_poll}")
        lines += ["s", f"b {t} {P.encode(msg).hex()}", "s"]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def firmware_tests() -> str:
    r = subprocess.run(["make", "-C", str(ARDUINO_DIR), "host-test"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return str(BUILD_DIR / "host" / "firmware_tests")


@pytest.mark.parametrize("seed", range(12))
def test_sil_firmware_model_matches_the_firmware(firmware_tests, seed):
    events = session(seed)
    r = subprocess.run([firmware_tests, "--script"], input=firmware_script(events), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    printed = iter([line.split() for line in r.stdout.splitlines()])

    fw = FirmwareModel(FirmwareParams())
    fw.boot(0.0)
    t_poll, armed, brake_disarmed, faults = 0, 0, 0, 0
    sent: list = []
    for t, msg in events:
        while t_poll + POLL_US < t:
            t_poll += POLL_US
            sent += fw.check_watchdog(t_poll * 1e-6)
        for when in ("before", "after"):
            if when == "after":
                sent += fw.on_message(msg, t * 1e-6)
            words, want = next(printed), model_state(fw)
            got, got_faults = tuple(int(w) for w in words[:10]), words[10:]
            want_faults = [f"{m.code}:{m.detail}" for m in sent if isinstance(m, P.Fault)]
            same = all(w is None or g == w for g, w in zip(got, want, strict=True))
            assert same and got_faults == want_faults, (
                f"seed {seed}, {when} {type(msg).__name__} at {t} us: firmware {got} {got_faults}, model "
                f"{want} {want_faults} (armed status faults seq, en ticks rev x2, Fault code:detail)")
            faults += len(want_faults)
            sent = []
        armed += fw.armed
        brake_disarmed += fw.outputs.brake and not fw.armed
    assert next(printed, None) is None
    # the sessions reach the interesting states, so the comparison covers them
    c = fw.counters
    assert armed and brake_disarmed and faults, (armed, brake_disarmed, faults)
    assert c.watchdog_trips and c.stale_commands and c.configs, c
