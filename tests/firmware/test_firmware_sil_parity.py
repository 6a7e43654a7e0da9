"""The SIL device's firmware model against the firmware itself: the same random sessions through
both (`sim.device.firmware.FirmwareModel` and the C++ state machine on the host shim, run by
`firmware_tests --script`) give the same arming, status, latched faults, echoed command seq,
bridge outputs (enable, PWM ticks, direction) and Fault messages (code, detail) after every event:
host frames, e-stop input changes and battery steps (the latched e-stop and RESET, undervoltage
under BRAKE)."""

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

F = P.CommandFlags
POLL_US = 500  # the firmware's loop polls on this grid; host frames land 37 us off it, so no
EVENT_OFFSET_US = 37  # watchdog comparison ever falls exactly on its boundary (float vs integer)
FLAG_CHOICES = [F.ENABLE] * 12 + [
    F(0), F(0), F.BRAKE, F.ENABLE | F.BRAKE, F.ESTOP, F.ENABLE | F.ESTOP, F.BRAKE | F.ESTOP,
    F.RESET, F.RESET, F.RESET | F.BRAKE, F.RESET | F.ENABLE, F.RESET | F.ESTOP]
BATTERY_MV = [12000, 12000, 12000, 10500, 9000, 0]  # fine, low, under the cut-off, sense not wired
SETTLE_POLLS = 80  # polls at one instant after a battery step: the firmware's 1/8 filter settles


@dataclasses.dataclass(frozen=True)
class EstopInput:
    """The e-stop loop opens (True) or closes, seen at a loop poll."""

    open: bool


@dataclasses.dataclass(frozen=True)
class Battery:
    """The battery sense steps to ``mv``, held until the firmware's filter has settled."""

    mv: int


def _command(rng: random.Random, flags: F | None = None) -> P.Command:
    return P.Command(drive_duty=rng.randint(-10000, 10000), steer_duty=rng.randint(-10000, 10000),
                     flags=int(rng.choice(FLAG_CHOICES) if flags is None else flags))


def _host_message(rng: random.Random, t: int) -> P.Hello | P.Config | P.Ping | P.Command:
    r = rng.random()
    if r < 0.06:
        return P.Hello(protocol_version=P.PROTOCOL_VERSION + (1 if rng.random() < 0.15 else 0))
    if r < 0.12:
        return P.Config(watchdog_ms=rng.choice([1, 20, 100, 150, 300, 7000]),
                        feedback_period_us=rng.choice([100, 10_000, 2_000_000]),
                        pwm_hz=rng.choice([1000, 16_000, 17_777, 20_000, 24_999, 39_999, 60_000]),
                        drive_cpr=rng.choice([0, 2048]) if rng.random() < 0.2 else 2048,
                        steer_cpr=1024, telemetry_relay=rng.randrange(2))
    if r < 0.15:
        return P.Ping(host_time_us=t)
    return _command(rng)


def session(seed: int, events: int = 500) -> list[tuple[int, object]]:
    """(time us, event) of a random host and board: handshakes (some of another protocol version),
    Commands with every flag mix (RESET too), stale and duplicate seqs, Configs in and out of the
    limits, Pings, pauses long enough to trip the watchdog, the e-stop loop opening and closing, and
    battery steps (some right after a Command with BRAKE: a sag while braking). Board events fall on
    the poll grid, frames off it."""
    rng = random.Random(seed)
    seq, last_cmd, t, out, estop_open = 0, 0, 0, [], False  # t: on the poll grid, in polls
    for _ in range(events):
        after_enable = bool(out) and isinstance(out[-1][1], P.Command) and out[-1][1].flags & F.ENABLE
        long_pause = rng.random() < (0.3 if after_enable else 0.15)  # a silent host: the watchdog trips
        t += 1 + (rng.randrange(100, 700) if long_pause else rng.randrange(1, 40))
        r = rng.random()
        if (r < 0.03) if not estop_open else (r < 0.15):  # pressed now and then, for a few events
            estop_open = not estop_open
            out.append((t * POLL_US, EstopInput(estop_open)))
            continue
        if r < 0.06:
            if rng.random() < 0.4:  # a good battery, brake in force (e-stop reset), then the battery sags
                out.append((t * POLL_US, Battery(12000)))
                out.append(((t + 1) * POLL_US + EVENT_OFFSET_US, dataclasses.replace(
                    _command(rng, F.RESET | F.BRAKE), seq=seq)))
                last_cmd, seq, t = seq, (seq + 1) & 0xFFFF, t + 2
                out.append((t * POLL_US, Battery(9000)))
            else:
                out.append((t * POLL_US, Battery(rng.choice(BATTERY_MV))))
            continue
        t_us = t * POLL_US + EVENT_OFFSET_US
        msg = _host_message(rng, t_us)
        if isinstance(msg, P.Command):
            if rng.random() < 0.07:  # a duplicate or an old frame arriving late
                out.append((t_us, dataclasses.replace(msg, seq=(last_cmd - rng.randrange(0, 3)) & 0xFFFF)))
                continue
            last_cmd = seq
        out.append((t_us, dataclasses.replace(msg, seq=seq)))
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


def event_lines(t: int, event: object) -> list[str]:
    """The firmware's stdin for one event at ``t`` (after the polls up to it)."""
    if isinstance(event, EstopInput):
        return [f"e {int(event.open)}", f"p {t}"]
    if isinstance(event, Battery):
        return [f"v {event.mv}", *[f"p {t}"] * SETTLE_POLLS]
    return [f"b {t} {P.encode(event).hex()}"]


def firmware_script(events: list[tuple[int, object]]) -> str:
    """The firmware's stdin: polls on the loop's grid, each event at its time, a state line before
    and after each event."""
    lines, t_poll = [], 0
    for t, event in events:
        while t_poll + POLL_US <= t:
            t_poll += POLL_US
            lines.append(f"p {t_poll}")
        lines += ["s", *event_lines(t, event), "s"]
    return "\n".join(lines) + "\n"


def apply_event(fw: FirmwareModel, t_us: int, event: object) -> list:
    """The event through the model; returns what it sends."""
    t = t_us * 1e-6
    if isinstance(event, EstopInput):
        return fw.set_estop_input(event.open, t)
    if isinstance(event, Battery):
        return fw.battery(event.mv * 1e-3, t)
    return fw.on_message(event, t)


def fault_words(msgs: list) -> list[str]:
    """Fault messages as the firmware prints them, code:detail (an undervoltage's detail is the
    firmware's filtered mV at the crossing, the model's the step: compared by code only)."""
    return [f"{m.code}:{'*' if m.code == P.FaultCode.UNDERVOLTAGE else m.detail}" for m in msgs
            if isinstance(m, P.Fault)]


@dataclasses.dataclass
class Coverage:
    """States the sessions reached, so that the comparison is known to cover them."""

    armed: int = 0
    brake_disarmed: int = 0
    faults: int = 0
    reset_cleared: int = 0  # a RESET cleared a latched e-stop
    reset_refused: int = 0  # a RESET while the loop was open left it latched
    sag_under_brake: int = 0  # an undervoltage while BRAKE was in force

    def note(self, fw: FirmwareModel, before: tuple[bool, bool], event: object) -> None:
        estop_before, brake_before = before
        self.armed += fw.armed
        self.brake_disarmed += fw.outputs.brake and not fw.armed
        if isinstance(event, P.Command) and event.flags & F.RESET and estop_before:
            self.reset_cleared += not fw.estop
            self.reset_refused += fw.estop and fw.estop_input and not event.flags & F.ESTOP
        if isinstance(event, Battery) and brake_before and fw.undervoltage:
            self.sag_under_brake += 1


@pytest.fixture(scope="module")
def firmware_tests() -> str:
    r = subprocess.run(["make", "-C", str(ARDUINO_DIR), "host-test"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return str(BUILD_DIR / "host" / "firmware_tests")


@pytest.mark.parametrize("seed", range(12))
def test_sil_firmware_model_matches_the_firmware(firmware_tests, seed):
    events = session(seed)
    boot_open = seed % 4 == 3  # some sessions boot with the e-stop loop open
    r = subprocess.run([firmware_tests, "--script", *(["estop-open"] if boot_open else [])],
                       input=firmware_script(events), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    printed = iter([line.split() for line in r.stdout.splitlines()])

    fw = FirmwareModel(FirmwareParams())
    sent: list = fw.boot(0.0, estop_input=boot_open)
    t_poll, seen = 0, Coverage()
    for t, event in events:
        while t_poll + POLL_US <= t:
            t_poll += POLL_US
            sent += fw.check_watchdog(t_poll * 1e-6)
        before = (fw.estop, fw.outputs.brake)
        for when in ("before", "after"):
            if when == "after":
                sent += apply_event(fw, t, event)
            words, want = next(printed), model_state(fw)
            got, got_faults = tuple(int(w) for w in words[:10]), [
                w if not w.startswith(f"{int(P.FaultCode.UNDERVOLTAGE)}:") else w.split(":")[0] + ":*"
                for w in words[10:]]
            want_faults = fault_words(sent)
            same = all(w is None or g == w for g, w in zip(got, want, strict=True))
            assert same and got_faults == want_faults, (
                f"seed {seed}, {when} {event} at {t} us: firmware {got} {got_faults}, model "
                f"{want} {want_faults} (armed status faults seq, en ticks rev x2, Fault code:detail)")
            seen.faults += len(want_faults)
            sent = []
        seen.note(fw, before, event)
    assert next(printed, None) is None
    # the sessions reach the interesting states, so the comparison covers them
    c = fw.counters
    assert seen.armed and seen.brake_disarmed and seen.faults, seen
    assert seen.reset_cleared and seen.reset_refused and seen.sag_under_brake, seen
    assert c.watchdog_trips and c.stale_commands and c.configs, c
