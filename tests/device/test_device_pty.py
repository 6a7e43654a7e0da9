"""The SIL device over a real pty with pyserial: the behaviour a runtime sees (real time, short)."""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import replace

import pytest
import serial
from device_host import Host

from protocol import (
    Command,
    CommandFlags,
    Config,
    Faults,
    Feedback,
    Hello,
    Log,
    Ping,
    Pong,
    Status,
    TelemetryControl,
    TelemetryState,
    encode,
)
from sim.device import DeviceConfig, FaultParams, start_device
from tests.support.lateness import slack_s
from tests.support.scheduling import sched_fifo_allowed
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.sil, pytest.mark.timeout(60)]
EN = int(CommandFlags.ENABLE)


def test_handshake_config_and_feedback_at_the_configured_period(proc_device):
    device, host = proc_device, Host(proc_device.port)
    ack = host.handshake(feedback_period_us=1000)
    assert ack.result == 0 and ack.feedback_period_us == 1000
    host.pump(0.05)
    snap0 = device.snapshot()
    t0 = time.monotonic()
    fbs = [m for m in host.pump(0.5) if isinstance(m, Feedback)]
    wall = time.monotonic() - t0
    snap1 = device.snapshot()
    host.close()
    # a loaded 2-core machine may stall the device: many periods must still be served ...
    assert len(fbs) >= 0.3 * wall / 1e-3
    deltas = [(b.mcu_time_us - a.mcu_time_us) & 0xFFFFFFFF for a, b in zip(fbs, fbs[1:], strict=False)]
    assert statistics.median(deltas) == pytest.approx(1000, abs=100)
    # ... and the device time moved with the wall clock (the no-drift grid is test_device_firmware's)
    assert snap1["t"] - snap0["t"] == pytest.approx(wall, abs=0.05)
    assert all(f.status & Status.HOST_SEEN and f.status & Status.CONFIGURED for f in fbs)


def test_commands_move_the_plant_and_their_seq_is_echoed(device, host):
    host.handshake(feedback_period_us=2000)
    host.arm()
    seq = 0
    for _ in range(100):
        seq = host.send(Command(drive_duty=4000, steer_duty=0, flags=EN))
        host.pump(0.005)
    fb = host.until(lambda m: isinstance(m, Feedback) and m.last_cmd_seq == seq)
    assert fb.status & Status.ARMED and fb.drive_count > 0
    snap = device.snapshot()
    assert snap["plant"]["v"] > 0.2 and snap["armed"] and snap["outputs"]["drive_duty"] == pytest.approx(0.4)
    travel = fb.drive_count / (device.plant.drive_enc.counts_per_unit)
    assert travel == pytest.approx(snap["plant"]["travel"], abs=0.02)


def test_watchdog_stops_the_motors_within_the_timeout(proc_device):
    device, host = proc_device, Host(proc_device.port)
    host.handshake(watchdog_ms=100, feedback_period_us=2000)
    for _attempt in range(5):  # a heavily loaded machine can stall the host past the watchdog: retry
        host.arm()
        for _ in range(20):
            host.send(Command(drive_duty=5000, flags=EN))
            host.pump(0.005)
        if device.snapshot()["armed"]:
            break
    t_last = time.monotonic()
    host.send(Command(drive_duty=5000, flags=EN))
    wait_for(lambda: device.snapshot()["outputs"]["coast"], 1.0, "the watchdog to coast the motors",
             period_s=0.002)
    snap = device.snapshot()
    # on the device's clock it trips 100 ms after the last command it received (the loop's
    # wake-up lateness is the only slack: about 1 ms on an idle machine, tens when others load it,
    # so the bound adds this run's bare timer lateness) ...
    assert 0.100 <= snap["tripped_t"] - snap["last_cmd_t"] <= 0.100 + slack_s(0.050)
    assert snap["firmware"]["commands"] >= 20
    # ... and never early on the host's clock
    assert time.monotonic() - t_last >= 0.095
    fb = host.until(lambda m: isinstance(m, Feedback) and m.status & Status.WATCHDOG_TRIPPED)
    assert not fb.status & Status.ARMED and snap["watchdog_tripped"]
    host.close()


def test_killed_host_process_leaves_the_port_up_and_the_watchdog_stops_the_motors(device):
    script = (
        "import sys, time, serial\n"
        "from protocol import Command, Config, Encoder, Hello\n"
        "s = serial.Serial(sys.argv[1], 1000000, timeout=0); e = Encoder()\n"
        "s.write(e.encode(Hello())); s.write(e.encode(Config(watchdog_ms=100))); time.sleep(0.05)\n"  # acked
        "s.write(e.encode(Command(flags=0))); print('ready', flush=True)\n"
        "while True:\n"
        "    s.write(e.encode(Command(drive_duty=6000, flags=1))); time.sleep(0.005)\n"  # paces the stream
    )
    proc = subprocess.Popen([sys.executable, "-c", script, device.port], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        wait_for(lambda: device.snapshot()["armed"], 3.0, "the host to arm the device")
        wait_for(lambda: device.snapshot()["plant"]["v"] > 0.1, 2.0,
                 lambda: f"the robot to drive: {device.snapshot()['plant']}")
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    wait_for(lambda: device.snapshot()["outputs"]["coast"], 0.5, "the watchdog to coast the motors",
             period_s=0.002)
    snap = device.snapshot()
    assert snap["watchdog_tripped"] and snap["port"]["present"]
    assert 0.100 <= snap["tripped_t"] - snap["last_cmd_t"] <= 0.100 + slack_s(0.050)  # as above
    h = Host(device.port)  # the port is still there for the next host
    try:
        assert h.handshake().result == 0
    finally:
        h.close()


def test_vanish_and_return_fails_the_opener_then_serves_a_new_one(device, host):
    host.handshake(watchdog_ms=100)  # disarmed by the watchdog while away: the next host may configure
    host.arm()
    device.vanish(0.3)
    with pytest.raises(serial.SerialException):
        for _ in range(50):
            host.ser.read(100)
            host.ser.write(b"\x00")
            time.sleep(0.005)  # paces the writes until one fails on the vanished port
    assert not os.path.exists(device.port)
    host.close()
    t_gone = time.monotonic()
    wait_for(lambda: os.path.exists(device.port), 3.0, "the port to come back")
    assert time.monotonic() - t_gone >= 0.25  # it stayed away for its 0.3 s
    h = Host(device.port)
    try:
        assert h.handshake().result == 0
        h.arm()
        snap = device.snapshot()
        assert snap["port"]["vanishes"] == 1 and snap["port"]["returns"] == 1 and snap["armed"]
    finally:
        h.close()


def test_vanish_with_reboot_restarts_the_mcu(device, host):
    host.handshake(watchdog_ms=100)
    host.arm()
    for _ in range(30):
        host.send(Command(drive_duty=5000, flags=EN))
        host.pump(0.005)
    before = host.until(lambda m: isinstance(m, Feedback))
    assert before.drive_count > 100
    device.vanish(0.1, reboot=True)
    host.close()
    wait_for(lambda: os.path.exists(device.port), 3.0, "the port to come back")
    h = Host(device.port)
    try:
        h.handshake()
        fb = h.until(lambda m: isinstance(m, Feedback))
        assert fb.mcu_time_us < before.mcu_time_us and not fb.status & Status.ARMED
        assert abs(fb.drive_count) < before.drive_count
    finally:
        h.close()


def test_byte_corruption_is_rejected_and_counted_never_crashes(device, host):
    host.handshake(feedback_period_us=1000)
    host.arm()
    device.set_faults(corrupt_rate=0.01, drop_rate=0.002)
    for _ in range(300):
        host.send(Command(drive_duty=3000, flags=EN))
        host.pump(0.002)
    snap = device.snapshot()
    assert snap["rx"]["corrupted"] > 0 and snap["tx"]["corrupted"] > 0
    assert snap["decoder"]["crc_errors"] + snap["decoder"]["framing_errors"] > 0
    assert host.dec.stats.crc_errors + host.dec.stats.framing_errors > 0
    assert snap["firmware"]["commands"] > 200  # most commands still got through
    assert snap["faults"] & (1 << 3) or snap["armed"] is False or snap["faults"] == 0
    device.set_faults(corrupt_rate=0.0, drop_rate=0.0)
    assert host.until(lambda m: isinstance(m, Feedback))


def test_garbage_never_moves_a_motor(device, host):
    host.handshake()
    rnd = bytes((i * 73 + 11) % 256 for i in range(20000))
    host.ser.write(rnd)
    host.pump(0.1)
    snap = device.snapshot()
    assert snap["outputs"]["coast"] and not snap["armed"] and snap["plant"]["v"] == 0.0
    # the Mega takes 20 kB in about 0.2 s at 1 Mbaud (its ring overruns meanwhile: a frame right
    # behind the burst would lose bytes too), then it answers again
    wait_for(lambda: device.snapshot()["rx_path"]["chain"] == 0, 3.0, "the burst taken")
    dec = device.snapshot()["decoder"]
    assert dec["frames"] >= 2 and dec["framing_errors"] + dec["crc_errors"] > 0
    assert host.handshake().result == 0  # still serving


def test_added_latency_shows_in_the_ping_round_trip(device, host):
    host.handshake()

    def rtt() -> float:
        t0 = time.monotonic()
        host.send(Ping(host_time_us=12345))
        host.until(lambda m: isinstance(m, Pong) and m.host_time_us == 12345)
        return time.monotonic() - t0

    base = min(rtt() for _ in range(5))
    device.set_faults(latency_ms=10.0)
    slow = min(rtt() for _ in range(3))
    assert 0.020 <= slow < base + 0.030  # 10 ms each way on top of the link as it was


def test_telemetry_frames_are_relayed_verbatim_to_the_esp32_port(device, host):
    esp = serial.Serial(device.telemetry_port, 115200, timeout=0)
    try:
        host.handshake()
        frames = [encode(TelemetryState(seq=40, sample=7, x=1.5, v=0.6)),
                  encode(TelemetryControl(seq=41, sample=7, eps_hat=float("nan")))]
        for f in frames:
            host.ser.write(f)
        host.send(Command(flags=0))  # not relayed
        deadline, got = time.monotonic() + 1.0, b""
        while len(got) < sum(map(len, frames)) and time.monotonic() < deadline:
            got += esp.read(4096)
            time.sleep(0.002)  # the read's poll period
        assert got == b"".join(frames)
    finally:
        esp.close()


def _read_esp32(esp, want: int, seconds: float = 2.0) -> bytes:
    deadline, got = time.monotonic() + seconds, b""
    while len(got) < want and time.monotonic() < deadline:
        got += esp.read(4096)
        time.sleep(0.002)  # the read's poll period
    return got + esp.read(4096)


@pytest.mark.timeout(20)
def test_a_stalled_loop_relays_its_caught_up_telemetry_without_drops(device, host):
    """The host keeps sending telemetry at 25 Hz while the device's loop is stalled; on catching up
    the Mega would have relayed each pair as it came, so none is lost (the ring drains in device time)."""
    esp = serial.Serial(device.telemetry_port, 115200, timeout=0)
    try:
        host.handshake()
        stall = threading.Thread(target=device.call, args=(lambda now: time.sleep(0.4),))  # the stall itself
        stall.start()
        time.sleep(0.02)  # the stall under way before the writes (the device shows no sign of it)
        frames = []
        for i in range(8):  # 8 pairs (~930 B) reach the pty during the stall
            pair = [encode(TelemetryState(seq=2 * i, sample=i, x=0.1 * i)),
                    encode(TelemetryControl(seq=2 * i + 1, sample=i, eps_hat=0.5))]
            host.ser.write(b"".join(pair))
            frames += pair
            time.sleep(0.04)  # paces the pairs over the stall
        stall.join()
        got = _read_esp32(esp, sum(map(len, frames)))
        snap = device.snapshot()
        assert snap["relay_dropped"] == 0 and not snap["faults"] & Faults.RELAY_OVERFLOW
        assert got == b"".join(frames)  # all of them, verbatim and in order
    finally:
        esp.close()


@pytest.mark.timeout(20)
def test_a_host_outrunning_serial1_overflows_the_relay_ring():
    """60 frames (3.4 kB, 67 ms of Serial1 at 500 kbaud) written at once: a real overrun. The Mega's
    receive path is out of the way ([device.firmware] rx_bytes_per_ms = 0): with it, its own ring
    would overrun first (its loop takes about 37 B/ms of the 100 B/ms the UART brings)."""
    cfg = DeviceConfig()
    device = start_device(cfg.with_device(firmware=replace(cfg.device.firmware, rx_bytes_per_ms=0.0)),
                          process=False)
    host = Host(device.port)
    esp = serial.Serial(device.telemetry_port, 115200, timeout=0)
    try:
        host.handshake()
        host.ser.write(b"".join(encode(TelemetryState(seq=i, sample=i)) for i in range(60)))
        host.pump(0.2)
        _read_esp32(esp, 1 << 20, 0.2)
        snap = device.snapshot()
        assert snap["firmware"]["relayed"] == 60 and snap["relay_dropped"] >= 20
        assert snap["faults"] & Faults.RELAY_OVERFLOW
    finally:
        esp.close()
        host.close()
        device.stop()


def wired_device(**wire):
    """An in-process device with ``[device.wire]`` keys set, and a host on its port."""
    cfg = DeviceConfig()
    dev = start_device(cfg.with_device(wire=replace(cfg.device.wire, **wire)), process=False)
    return dev, Host(dev.port)


def test_wire_time_emulation_delays_bytes_at_the_baud_rate():
    # 115 200 baud carries the 100 Hz Feedback (3 kB/s) with room, so the handshake never loses a
    # reply to the transmit ring, and still takes ~2.4 ms for the 28 bytes below (a pty: ~0.1 ms)
    baud = 115_200
    dev, h = wired_device(baud=baud)
    try:
        h.handshake()
        t0 = time.monotonic()
        h.send(Ping(host_time_us=1))
        h.until(lambda m: isinstance(m, Pong))
        # Ping 12 B in, Pong 16 B out (plus Feedbacks queued ahead of it): >= 28 bytes x 10 bits / baud
        assert time.monotonic() - t0 >= 28 * 10 / baud
        h.send(Config(feedback_period_us=1000))  # 30 B a millisecond (30 kB/s) cannot fit: frames drop
        h.pump(0.3)
        assert dev.snapshot()["tx"]["overflow"] > 50
    finally:
        h.close()
        dev.stop()


def test_configured_faults_schedule_an_outage():
    cfg = DeviceConfig().with_device(faults=FaultParams(outage_at_s=0.2, outage_s=0.3))
    dev = start_device(cfg, process=False)
    h = Host(dev.port)
    try:
        h.pump(0.25)
        h.received.clear()
        quiet = [m for m in h.pump(0.2) if isinstance(m, Feedback)]
        assert quiet == []
        h.pump(0.15)
        assert [m for m in h.pump(0.1) if isinstance(m, Feedback)]
    finally:
        h.close()
        dev.stop()


def test_process_device_handle_and_cleanup():
    dev = start_device(DeviceConfig(), process=True)
    h = None
    try:
        assert dev.alive and dev.pid != os.getpid()
        h = Host(dev.port)
        assert h.handshake().result == 0
        changed = dev.set_faults(latency_ms=1.5)
        assert changed["latency_ms"] == 1.5
        snap = dev.snapshot()
        assert snap["host_seen"] and snap["firmware"]["hellos"] == 1
        with pytest.raises(Exception, match="drop_rate"):
            dev.set_faults(drop_rate=2.0)
        assert dev.alive  # a bad request is answered, not fatal
        dev.estop_input(True)
        assert dev.snapshot()["estop"]
        fb = h.until(lambda m: isinstance(m, Feedback) and m.status & Status.ESTOP)
        assert fb.faults & (1 << 1)  # Faults.ESTOP_INPUT
    finally:
        if h is not None:
            h.close()
        dev.stop()
    assert not dev.alive and not os.path.exists(dev.port)


def test_clmr_device_command_prints_a_port_that_serves():
    proc = subprocess.Popen([sys.executable, "-m", "jetson.cli", "device", "--json", "--duration", "5"],
                            stdout=subprocess.PIPE, text=True)
    try:
        info = json.loads(proc.stdout.readline())
        h = Host(info["port"])
        try:
            assert h.handshake().result == 0
            fb = h.until(lambda m: isinstance(m, Feedback), what="a Feedback")
            assert fb.status & Status.HOST_SEEN and not fb.status & Status.ARMED  # serves this host, disarmed
        finally:
            h.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(5) == 0
    assert not os.path.exists(info["port"])


def test_vanish_until_appear_and_relay_overflow_counted():
    dev, h = wired_device(relay_baud=9600)
    try:
        h.handshake()
        for i in range(40):  # 40 x 62 B at 9600 baud is 2.6 s of Serial1: most cannot be buffered
            h.ser.write(encode(TelemetryState(seq=i, sample=i)))
            time.sleep(0.002)  # paces the writes: within the Mega's budget (about 37 B/ms), none lost
        h.pump(0.2)
        snap = dev.snapshot()
        assert snap["firmware"]["relayed"] == 40 and 30 <= snap["relay_dropped"] < 40
        assert snap["faults"] & (1 << 12)  # Faults.RELAY_OVERFLOW
        dev.vanish()  # until appear()
        wait_for(lambda: not os.path.exists(dev.port) and not dev.snapshot()["port"]["present"], 2.0,
                 "the port to vanish")
        time.sleep(0.2)  # and it stays away until appear()
        assert not os.path.exists(dev.port) and not dev.snapshot()["port"]["present"]
        dev.appear()
        assert os.path.exists(dev.port)
    finally:
        h.close()
        dev.stop()


def test_reset_on_open_reboots_the_mcu_like_dtr():
    cfg = DeviceConfig()
    cfg = cfg.with_device(firmware=type(cfg.device.firmware)(reset_on_open=True, boot_s=0.2))
    dev = start_device(cfg, process=False)
    try:
        t_open = time.monotonic()  # before the open: the device's boot starts when it sees the open
        h = Host(dev.port)
        snap = wait_for(lambda: (lambda s: s if s["resets"] >= 1 else None)(dev.snapshot()), 2.0,
                        "the open to reset the MCU")
        assert snap["resets"] == 1 and snap["booting"]
        # the start-up's boot messages (Hello, the BOOT Log), written while the host opened but before the
        # device saw the open, may be waiting (as a Mega's last bytes before DTR): the boot Hello that
        # counts is the one after boot_s
        assert all(isinstance(m, (Hello, Log)) and m.seq <= 1 for m in h.pump()), h.received
        h.ser.write(b"\x00" + encode(Hello()))  # lost in the bootloader
        hello = h.until(lambda m: isinstance(m, Hello), timeout=2.0)  # the boot Hello, after boot_s
        assert time.monotonic() - t_open >= 0.2 and hello.build_id == cfg.device.firmware.build_id
        assert dev.snapshot()["firmware"]["hellos"] == 0
        assert h.handshake().result == 0
        h.close()
        h = Host(dev.port)  # every open resets it again
        wait_for(lambda: dev.snapshot()["resets"] >= 2, 2.0, "the second open to reset the MCU")
        assert dev.snapshot()["resets"] == 2
        h.close()
    finally:
        dev.stop()


def test_device_process_exits_when_its_parent_dies():
    script = ("import json, time\nfrom sim.device import start_device\n"
              "dev = start_device()\nprint(json.dumps({'pid': dev.pid, 'port': dev.port}), flush=True)\n"
              "time.sleep(60)\n")  # the parent lives until the test kills it
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    info = json.loads(parent.stdout.readline())
    assert os.path.exists(info["port"])
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    wait_for(lambda: not os.path.exists(info["port"]) and not _alive(info["pid"]), 5.0,
             "the orphaned device to stop", period_s=0.05)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie waiting for its reaper is not running
        return f.read().split(")")[1].split()[0] != "Z"


def test_scheduling_is_applied_to_the_device_loop_or_reported():
    from sim.device.device_config import SchedulingParams

    cfg = DeviceConfig().with_device(scheduling=SchedulingParams(realtime_priority=10, cpu=0))
    dev = start_device(cfg, process=False)
    try:
        dev.snapshot()  # the loop has started
        tid = dev.loop_thread_id
        assert tid is not None
        if not sched_fifo_allowed():  # no CAP_SYS_NICE here: said, not silently ignored
            assert any("SCHED_FIFO" in p for p in dev.scheduling_problems)
        else:  # allowed: it must have been applied
            assert dev.scheduling_problems == []
            assert os.sched_getscheduler(tid) == os.SCHED_FIFO and os.sched_getaffinity(tid) == {0}
    finally:
        dev.stop()
