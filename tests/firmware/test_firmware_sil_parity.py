"""The SIL device's firmware model against the firmware itself: the same random sessions through
both (`sim.device.firmware_model.FirmwareModel` and the C++ state machine on the host shim, run by
`firmware_tests --script`) give the same arming, status, latched faults, echoed command seq,
bridge outputs (enable, PWM ticks, direction), Fault messages (code, detail) and the e-stop reset
Logs (RESET, RESET_REFUSED with their source or refusal) after every event: host frames (telemetry
to relay too), e-stop input changes, reset button presses (debounced, under the settle rule),
MCU restarts (the latch kept in EEPROM), battery steps (the latched e-stop and RESET edges,
undervoltage under BRAKE), Serial1's ring filling up (RELAY_OVERFLOW) and encoders counting
impossible transitions (DRIVE_ENCODER / STEER_ENCODER at the next Feedback)."""

from __future__ import annotations

import collections
import dataclasses
import random
import subprocess

import pytest

import protocol as P
from sim.device.device_config import FirmwareParams
from sim.device.firmware_model import FirmwareModel, Sensors, pwm_ticks
from sim.device.pil_board import ARDUINO_DIR, BUILD_DIR

pytestmark = pytest.mark.timeout(240)

F = P.CommandFlags
POLL_US = 500  # the firmware's loop polls on this grid; host frames land 37 us off it, so no
EVENT_OFFSET_US = 37  # watchdog comparison ever falls exactly on its boundary (float vs integer)
FLAG_CHOICES = [F.ENABLE] * 12 + [
    F(0), F(0), F.BRAKE, F.ENABLE | F.BRAKE, F.ESTOP, F.ENABLE | F.ESTOP, F.BRAKE | F.ESTOP,
    F.RESET, F.RESET, F.RESET | F.BRAKE, F.RESET | F.ENABLE, F.RESET | F.ESTOP]
BATTERY_MV = [12000, 12000, 12000, 10500, 9000, 0]  # fine, low, under the cut-off, sense not wired
SETTLE_POLLS = 80  # polls at one instant after a battery step: the firmware's 1/8 filter settles
FEEDBACK_EPS_S = 1e-9  # the model's float feedback schedule against the firmware's integer one


@dataclasses.dataclass(frozen=True)
class EstopInput:
    """The e-stop loop opens (True) or closes, seen at a loop poll."""

    open: bool


@dataclasses.dataclass(frozen=True)
class ResetButton:
    """The reset button is pressed (True) or released, seen at a loop poll."""

    pressed: bool


@dataclasses.dataclass(frozen=True)
class Restart:
    """The MCU restarts (watchdog, DTR, power): a new firmware on the same board, seen at a poll."""


@dataclasses.dataclass(frozen=True)
class Battery:
    """The battery sense steps to ``mv``, held until the firmware's filter has settled."""

    mv: int


@dataclasses.dataclass(frozen=True)
class BoardChange:
    """Serial1's transmit ring gets room for ``relay_room`` more bytes (until relayed frames take
    some), or the encoders' counts of invalid transitions since reset become ``enc_errors``
    (cumulative, u16: drive, steer)."""

    relay_room: int | None = None
    enc_errors: tuple[int, int] | None = None


@dataclasses.dataclass
class Board:
    """The test's side of the board for the model: what the firmware's HAL shim holds."""

    relay_room: int = 1 << 20
    relay_dropped: int = 0
    enc_errors: tuple[int, int] = (0, 0)
    battery_mv: int = 12000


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


def _board_event(rng: random.Random, before: list[tuple[int, object]]) -> BoardChange:
    """Serial1's ring: room for none, exactly one frame, one byte short of it, or plenty; or the
    encoders counting more invalid transitions (one of them, or both; the u16 counts wrap)."""
    if rng.random() < 0.5:
        frame = len(P.encode(rng.choice([P.TelemetryState(), P.TelemetryControl()])))
        return BoardChange(relay_room=rng.choice([0, frame, frame - 1, 1 << 20]))
    last = next((e.enc_errors for _, e in reversed(before) if isinstance(e, BoardChange) and e.enc_errors),
                (0, 0))
    step = rng.choice([(1, 0), (0, 1), (3, 2), (0xFFFF, 0)])
    return BoardChange(enc_errors=((last[0] + step[0]) & 0xFFFF, (last[1] + step[1]) & 0xFFFF))


def session(seed: int, events: int = 500) -> list[tuple[int, object]]:
    """(time us, event) of a random host and board: handshakes (some of another protocol version),
    Commands with every flag mix (RESET too), stale and duplicate seqs, Configs in and out of the
    limits, Pings, pauses long enough to trip the watchdog, the e-stop loop opening and closing, and
    battery steps (some right after a Command with BRAKE: a sag while braking); and, drawn from a
    second stream so that the first one's session stays as it was, telemetry frames to relay,
    Serial1's ring filling up and encoder errors. Board events fall on the poll grid, frames off it."""
    rng, extra = random.Random(seed), random.Random(seed + 0x5EED)
    seq, last_cmd, t, out, estop_open = 0, 0, 0, [], False  # t: on the poll grid, in polls
    prev: object = None  # the first stream's last event
    for _ in range(events):
        if extra.random() < 0.2:
            t += 1 + extra.randrange(1, 40)
            if extra.random() < 0.6:  # relayed to Serial1 when telemetry_relay is on
                frame = P.TelemetryState(t_ms=t // 2) if extra.random() < 0.5 else P.TelemetryControl()
                out.append((t * POLL_US + EVENT_OFFSET_US, dataclasses.replace(frame, seq=seq)))
                seq = (seq + 1) & 0xFFFF
            else:
                out.append((t * POLL_US, _board_event(extra, out)))
        after_enable = isinstance(prev, P.Command) and prev.flags & F.ENABLE
        long_pause = rng.random() < (0.3 if after_enable else 0.15)  # a silent host: the watchdog trips
        t += 1 + (rng.randrange(100, 700) if long_pause else rng.randrange(1, 40))
        r = rng.random()
        if (r < 0.03) if not estop_open else (r < 0.15):  # pressed now and then, for a few events
            estop_open = not estop_open
            out.append((t * POLL_US, EstopInput(estop_open)))
            if not estop_open and extra.random() < 0.5:  # a reset soon after the closing: refused
                gap = extra.choice([0, 10, 20, 40, 100, 199, 200, 201, 400])  # polls (200: 100 ms)
                flags = extra.choice([F.RESET, F.RESET, F.RESET | F.ESTOP, F.RESET | F.ENABLE])
                out.append(((t + gap) * POLL_US + EVENT_OFFSET_US, dataclasses.replace(
                    _command(extra, F(0)), seq=seq)))
                out.append(((t + gap + 1) * POLL_US + EVENT_OFFSET_US, dataclasses.replace(
                    _command(extra, flags), seq=(seq + 1) & 0xFFFF)))
                last_cmd, seq, t = (seq + 1) & 0xFFFF, (seq + 2) & 0xFFFF, t + gap + 1
        elif extra.random() < 0.04:  # the reset button: a press of 5..150 ms (debounce: 20 ms)
            hold = extra.choice([10, 39, 40, 41, 100, 300])  # polls
            out.append((t * POLL_US, ResetButton(True)))
            if extra.random() < 0.3:  # a bounce
                out.append(((t + 3) * POLL_US, ResetButton(False)))
                out.append(((t + 5) * POLL_US, ResetButton(True)))
            out.append(((t + hold) * POLL_US, ResetButton(False)))
            t += hold
        elif extra.random() < 0.01:
            out.append((t * POLL_US, Restart()))
        elif r < 0.06:
            if rng.random() < 0.4:  # a good battery, brake in force (e-stop reset), then the battery sags
                out.append((t * POLL_US, Battery(12000)))
                out.append(((t + 1) * POLL_US + EVENT_OFFSET_US, dataclasses.replace(
                    _command(rng, F.RESET | F.BRAKE), seq=seq)))
                last_cmd, seq, t = seq, (seq + 1) & 0xFFFF, t + 2
                out.append((t * POLL_US, Battery(9000)))
            else:
                out.append((t * POLL_US, Battery(rng.choice(BATTERY_MV))))
        else:
            t_us = t * POLL_US + EVENT_OFFSET_US
            msg = _host_message(rng, t_us)
            if isinstance(msg, P.Command) and rng.random() < 0.07:  # a duplicate or an old frame, late
                out.append((t_us, dataclasses.replace(msg, seq=(last_cmd - rng.randrange(0, 3)) & 0xFFFF)))
            else:
                if isinstance(msg, P.Command):
                    last_cmd = seq
                out.append((t_us, dataclasses.replace(msg, seq=seq)))
                seq = (seq + 1) & 0xFFFF
        prev = out[-1][1]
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
    if isinstance(event, ResetButton):
        return [f"k {int(event.pressed)}", f"p {t}"]
    if isinstance(event, Restart):
        return [f"x {t}", f"p {t}"]
    if isinstance(event, Battery):
        return [f"v {event.mv}", *[f"p {t}"] * SETTLE_POLLS]
    if isinstance(event, BoardChange):
        return [f"r {event.relay_room}" if event.enc_errors is None else "q {} {}".format(*event.enc_errors)]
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


def restarted(fw: FirmwareModel, board: Board, t: float) -> tuple[FirmwareModel, list]:
    """The MCU restarts at ``t``, as the SIL device's reboot: a new model with the old one's EEPROM
    latch and input levels, booted, then the poll the firmware's script runs at once."""
    new = FirmwareModel(FirmwareParams(), eeprom_latch=fw.eeprom_latch, reset_button=fw.reset_button,
                        counters=fw.counters)
    out = new.boot(t, estop_input=fw.estop_input)
    board.relay_room, board.relay_dropped, board.enc_errors = 1 << 20, 0, (0, 0)  # a fresh board
    out += new.poll_inputs(t) + new.battery(board.battery_mv * 1e-3, t)
    return new, out


def apply_event(fw: FirmwareModel, board: Board, t_us: int, event: object) -> list:
    """The event through the model (Serial1's ring and the encoders kept in ``board``, as the
    SIL device's server and plant do); returns what it sends."""
    t = t_us * 1e-6
    if isinstance(event, EstopInput):
        return fw.set_estop_input(event.open, t) + fw.poll_inputs(t)
    if isinstance(event, ResetButton):
        return fw.set_reset_button(event.pressed, t) + fw.poll_inputs(t)
    if isinstance(event, Battery):
        board.battery_mv = event.mv
        return fw.battery(event.mv * 1e-3, t)
    if isinstance(event, BoardChange):
        board.relay_room = board.relay_room if event.relay_room is None else event.relay_room
        board.enc_errors = event.enc_errors or board.enc_errors
        return []
    out = fw.on_message(event, t)
    if fw.relays(event):
        frame = len(P.encode(event))
        if frame > board.relay_room:
            board.relay_dropped += 1
            out += fw.relay_overflow(board.relay_dropped, t)
        else:
            board.relay_room -= frame
    return out


def poll(fw: FirmwareModel, board: Board, t_us: int) -> list:
    """One loop poll of the model at ``t_us``: the inputs, the watchdog, then a Feedback if due."""
    t = t_us * 1e-6
    out = fw.poll_inputs(t) + fw.check_watchdog(t)
    if fw.feedback_due(t + FEEDBACK_EPS_S):
        errors = Sensors(drive_errors=board.enc_errors[0], steer_errors=board.enc_errors[1])
        out += fw.feedback(t + FEEDBACK_EPS_S, errors)
    return out


def fault_words(msgs: list) -> list[str]:
    """Fault messages as the firmware prints them, code:detail (an undervoltage's detail is the
    firmware's filtered mV at the crossing, the model's the step: compared by code only), then the
    reset Logs as Lcode:arg."""
    faults = [f"{m.code}:{'*' if m.code == P.FaultCode.UNDERVOLTAGE else m.detail}" for m in msgs
              if isinstance(m, P.Fault)]
    return faults + [f"L{m.code}:{m.arg}" for m in msgs
                     if isinstance(m, P.Log) and m.code in (P.LogCode.RESET, P.LogCode.RESET_REFUSED)]


@dataclasses.dataclass
class Coverage:
    """States the sessions reached, so that the comparison is known to cover them."""

    armed: int = 0
    brake_disarmed: int = 0
    faults: int = 0
    reset_cleared: int = 0  # a RESET cleared a latched e-stop
    reset_refused: int = 0  # a RESET while the loop was open left it latched
    logs: collections.Counter = dataclasses.field(default_factory=collections.Counter)  # reset Logs
    restarts_latched: int = 0  # an MCU restart with the latch set kept it
    sag_under_brake: int = 0  # an undervoltage while BRAKE was in force
    codes: collections.Counter = dataclasses.field(default_factory=collections.Counter)  # Fault codes sent

    def note(self, fw: FirmwareModel, before: tuple[bool, bool], event: object) -> None:
        estop_before, brake_before = before
        self.armed += fw.armed
        self.brake_disarmed += fw.outputs.brake and not fw.armed
        if isinstance(event, P.Command) and event.flags & F.RESET and estop_before:
            self.reset_cleared += not fw.estop
            self.reset_refused += fw.estop and fw.estop_input and not event.flags & F.ESTOP
        if isinstance(event, Battery) and brake_before and fw.undervoltage:
            self.sag_under_brake += 1
        if isinstance(event, Restart) and estop_before:
            self.restarts_latched += fw.estop


@pytest.fixture(scope="module")
def firmware_tests() -> str:
    r = subprocess.run(["make", "-C", str(ARDUINO_DIR), "host-test"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return str(BUILD_DIR / "host" / "firmware_tests")


def compare(firmware_tests: str, seed: int) -> tuple[Coverage, object]:
    """One session through both; asserts they agree after every event; returns what it covered."""
    events = session(seed)
    boot_open = seed % 4 == 3  # some sessions boot with the e-stop loop open
    r = subprocess.run([firmware_tests, "--script", *(["estop-open"] if boot_open else [])],
                       input=firmware_script(events), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    printed = iter([line.split() for line in r.stdout.splitlines()])

    fw, board = FirmwareModel(FirmwareParams()), Board()
    sent: list = fw.boot(0.0, estop_input=boot_open)
    t_poll, seen = 0, Coverage()
    for t, event in events:
        while t_poll + POLL_US <= t:
            t_poll += POLL_US
            sent += poll(fw, board, t_poll)
        before = (fw.estop, fw.outputs.brake)
        for when in ("before", "after"):
            if when == "after":
                if isinstance(event, Restart):
                    fw, more = restarted(fw, board, t * 1e-6)
                    sent += more
                else:
                    sent += apply_event(fw, board, t, event)
            words, want = next(printed), model_state(fw)
            got, got_faults = tuple(int(w) for w in words[:10]), [
                w if not w.startswith(f"{int(P.FaultCode.UNDERVOLTAGE)}:") else w.split(":")[0] + ":*"
                for w in words[10:]]
            want_faults = fault_words(sent)
            same = all(w is None or g == w for g, w in zip(got, want, strict=True))
            assert same and got_faults == want_faults, (
                f"seed {seed}, {when} {event} at {t} us: firmware {got} {got_faults}, model "
                f"{want} {want_faults} (armed status faults seq, en ticks rev x2, Fault code:detail)")
            seen.faults += sum(1 for w in want_faults if not w.startswith("L"))
            seen.codes.update(int(m.code) for m in sent if isinstance(m, P.Fault))
            seen.logs.update(w for w in want_faults if w.startswith("L"))
            sent = []
        seen.note(fw, before, event)
    assert next(printed, None) is None
    # the sessions reach the interesting states, so the comparison covers them
    return seen, fw.counters


@pytest.fixture(scope="module")
def coverage() -> list:
    return []


@pytest.mark.parametrize("seed", range(12))
def test_sil_firmware_model_matches_the_firmware(firmware_tests, coverage, seed):
    seen, c = compare(firmware_tests, seed)
    coverage.append((seen, c))
    assert seen.faults and c.stale_commands and c.configs, (seen, c)


def test_the_sessions_cover_every_reset_outcome(coverage):
    """Over all seeds: the states the comparison must cover were reached (braking disarmed, RESET
    clearing and refused, a sag under BRAKE, watchdog trips, relayed frames and their overflow,
    encoder faults), every reset Log (HOST and BUTTON resets; refusals INPUT_OPEN, NOT_SETTLED,
    WITH_ESTOP) was compared, and MCU restarts kept a latched e-stop."""
    if len(coverage) < 12:
        pytest.skip("needs every seed of test_sil_firmware_model_matches_the_firmware in this run")
    seen = [s for s, _ in coverage]
    counters = [c for _, c in coverage]
    assert all(sum(getattr(s, k) for s in seen) for k in (
        "armed", "brake_disarmed", "reset_cleared", "reset_refused", "sag_under_brake")), seen
    assert all(sum(getattr(c, k) for c in counters) for k in ("watchdog_trips", "relayed")), counters
    codes = sum((s.codes for s in seen), collections.Counter())
    K = P.FaultCode
    assert all(codes[k] for k in (K.RELAY_OVERFLOW, K.DRIVE_ENCODER, K.STEER_ENCODER, K.WATCHDOG)), codes
    logs = sum((s.logs for s in seen), collections.Counter())
    R, X = int(P.LogCode.RESET), int(P.LogCode.RESET_REFUSED)
    want = [f"L{R}:{int(P.ResetSource.HOST)}", f"L{R}:{int(P.ResetSource.BUTTON)}",
            *(f"L{X}:{int(r)}" for r in P.ResetRefusal)]
    assert all(logs[k] for k in want), logs
    assert sum(s.restarts_latched for s in seen), "no restart with the e-stop latched"
