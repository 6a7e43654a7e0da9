"""``clmr sil``: the software-in-the-loop demo, no arguments needed.

Starts the SIL device (:func:`sim.device.start_device`, in its own process) and runs the Jetson
runtime (:class:`jetson.runtime.control_loop.runner.Runtime`) against the device's pty exactly as ``clmr run``
runs against ``/dev/ttyACM0``: by default the paper's circle, 25 s, Adaptive-NFTSMC in tracking
mode at 100 Hz. Shows progress, prints the summary, writes the run folder (``runs/<UTC>-sil``).
Being a demo on a simulated plant, it arms by itself at start (as ``clmr run --arm``, once the
steering zero has its first 250 potentiometer readings at rest: jetson/runtime/control_loop/estimator.py); on
a terminal the operator's keys still disarm, e-stop and re-arm.

With ``--ros`` the runtime's reference comes from ROS ``/cmd_vel`` through the ROS node of
:mod:`jetson.ros` (``clmr ros``'s; trailing ``name:=value`` arguments are its remappings and
parameters), and the plant's true pose is published on ``/sil/true_pose`` (stamped on the ROS
clock through :class:`DeviceClock`) as the ground truth of the node's ``/odom``.

The runtime only ever sees a port path: :func:`start_plant` is the seam where another plant
(e.g. the real firmware on a simulated AVR) can stand in for the SIL device. Of the runtime it
uses only its public API: :mod:`jetson.runtime.run_command` (``clmr run``'s options and
``execute``), :mod:`jetson.runtime.configuration.robot_config` and :mod:`jetson.runtime.control_loop.rates`.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from jetson.config import ConfigError, validate
from jetson.ros.ros_command import add_ros_arguments
from jetson.ros.ros_command import start as start_ros_node
from jetson.runtime.configuration.robot_config import RobotConfig, load_robot_config, robot_config
from jetson.runtime.control_loop.rates import runtime_rates
from jetson.runtime.run_command import add_run_arguments, execute, overrides_from_args
from protocol.database import DEFAULT_ROBOT_ID
from sim import mocap
from sim.truth import TRUE_POSE_TOPIC, TruthRecorder, report_truth  # TRUE_POSE_TOPIC: --ros's PoseStamped too

SIL_DURATION_S = 25.0  # Section 4
# The one definition of a SIL run's priorities: the device (its [device.scheduling], applied by
# the device itself) at this, the runtime's loop one above; both before best-effort work, as on
# the robot. `--realtime` or robot.toml's [device.scheduling] realtime_priority replace it.
SIL_RT_PRIORITY = 20
DEVICE_CPU, RUNTIME_CPU = 0, 1  # with two or more CPUs, each on its own (like two processors)
TRUE_POSE_HZ = 20.0


def configure(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p, default_duration=SIL_DURATION_S)
    p.add_argument("--faults", default="", metavar="K=V,...",
                   help="device link faults ([device.faults] keys), e.g. corrupt_rate=0.01,latency_ms=2")
    p.add_argument("--initial", choices=("rest", "paper"), default="rest",
                   help="plant's initial state: at rest on the reference's start, or Section 4's "
                        "(v = 1 m/s, omega = 1 rad/s, delta = delta_r)")
    p.add_argument("--disturbance", choices=("none", "drive", "both"), default="none",
                   help="Section 4.2 disturbance in the plant: none, drive channel, or both (literal)")
    p.add_argument("--physics", choices=("model", "mujoco"), default=None,
                   help="the plant's engine: model (the CLMR model, RK4) or mujoco (a car on contact "
                        "friction, the physics extra); default: [device.physics] engine of the config")
    p.add_argument("--firmware", action="store_true",
                   help="the real Mega firmware on a simulated ATmega2560 (simavr, sim/device/pil_board.py) "
                        "in place of the SIL device")
    p.add_argument("--no-telemetry", action="store_true",
                   help="skip the telemetry path (local Realtime Database, ESP32 forwarder, web page)")
    p.add_argument("--linger", type=float, default=0.0, metavar="S",
                   help="keep the local database and the page server up S seconds after the run "
                        "(the page then shows the robot stale); Ctrl-C ends it early")
    p.add_argument("--ros", action="store_true",
                   help="the reference from ROS /cmd_vel through the ROS node (clmr ros's: /odom, tf, "
                        "/joint_states, /diagnostics out); the plant's true pose on " + TRUE_POSE_TOPIC)
    add_ros_arguments(p)
    p.add_argument("--mocap", type=float, default=0.0, metavar="HZ",
                   help="a simulated motion capture sending the plant's true pose, noisy and late, to the "
                        "runtime's pose-fix input at HZ (sim/mocap.py; 0: none)")
    p.add_argument("--mocap-latency-ms", type=float, default=mocap.DEFAULT_LATENCY_S * 1e3, metavar="MS",
                   help="--mocap: each fix arrives this long after its stamp")
    p.add_argument("--mocap-noise-mm", type=float, default=mocap.DEFAULT_SIGMA_M * 1e3, metavar="MM",
                   help="--mocap: the position noise's sigma (the heading's: 0.3 deg)")
    p.add_argument("--realtime", type=int, default=None, metavar="PRIO",
                   help="SCHED_FIFO priority of the device loop (the runtime loop: one above), if permitted "
                        "(default: [device.scheduling] realtime_priority if the config sets it, else "
                        f"{SIL_RT_PRIORITY}; 0 = normal scheduling)")


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port free on ``host`` now (for --mocap's pose-fix input)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def sil_priority(cfg: RobotConfig, requested: int | None = None) -> int:
    """The device's SCHED_FIFO priority in a SIL run: ``--realtime``, else the config file's
    ``[device.scheduling] realtime_priority`` when it sets one, else :data:`SIL_RT_PRIORITY`."""
    from sim.device import device_config

    sched = device_config(dict(cfg.doc)).device.scheduling  # validated: ConfigError names the key
    if requested is not None:
        return requested
    in_file = "realtime_priority" in ((cfg.doc.get("device") or {}).get("scheduling") or {})
    return sched.realtime_priority if in_file else SIL_RT_PRIORITY


def device_config_for(cfg: RobotConfig, *, faults: str = "", initial: str = "rest",
                      disturbance: str = "none", realtime_priority: int = 0,
                      physics: str | None = None) -> Any:
    """The device's config: the same robot.toml (one definition of the robot), plus faults etc.;
    ``realtime_priority`` > 0 becomes its ``[device.scheduling]`` (on :data:`DEVICE_CPU` unless the
    file pins it elsewhere), which the device applies to its own loop; ``physics`` (``--physics``)
    replaces ``[device.physics] engine`` (None: the file's)."""
    from dataclasses import replace

    from sim.device import device_config, fault_params, paper_initial_state, parse_assignments
    from sim.physics.factory import require_engine, with_engine

    dcfg = with_engine(device_config(dict(cfg.doc)), physics)
    require_engine(dcfg.device.physics.engine)
    sched = dcfg.device.scheduling
    if realtime_priority != sched.realtime_priority:
        sched = validate(replace(sched, realtime_priority=realtime_priority), "device.scheduling")
    if realtime_priority > 0 and sched.cpu < 0 and (os.cpu_count() or 1) > 1:
        sched = replace(sched, cpu=DEVICE_CPU)
    dcfg = dcfg.with_device(scheduling=sched)
    if faults:
        dcfg = dcfg.with_device(faults=fault_params(dcfg.device.faults, parse_assignments(faults)))
    if initial == "paper":
        dcfg = dcfg.with_device(initial=paper_initial_state(dcfg.robot, cfg.runtime.reference.trajectory))
    if disturbance != "none":
        dist = replace(dcfg.device.disturbance, enabled=True, channels=disturbance)
        dcfg = dcfg.with_device(disturbance=dist)
    return dcfg


def sil_overrides(realtime_priority: int) -> dict[str, Any]:
    """Loop settings of a SIL run: one priority step above the device, on the other CPU."""
    if realtime_priority <= 0:
        return {}
    loop: dict[str, Any] = {"realtime_priority": realtime_priority + 1}
    if (os.cpu_count() or 1) > 1:
        loop["cpu"] = RUNTIME_CPU
    return {"loop": loop}


def launch(cfg: RobotConfig, *, faults: str = "", initial: str = "rest", disturbance: str = "none",
           realtime_priority: int = SIL_RT_PRIORITY, log=None, physics: str | None = None) -> Any:
    """Start the SIL device for ``cfg`` in its own process; returns its handle (``.port``, ``.stop()``).

    The device schedules its own loop (``[device.scheduling]``); what it could not do (no
    CAP_SYS_NICE) goes to ``log`` (default: stderr). ``physics``: the plant's engine, replacing
    ``[device.physics] engine`` (None: the config's)."""
    from sim.device import start_device

    dev = start_device(device_config_for(cfg, faults=faults, initial=initial, disturbance=disturbance,
                                         realtime_priority=realtime_priority, physics=physics), process=True)
    for problem in dev.snapshot().get("scheduling_problems", []) if realtime_priority > 0 else []:
        (log or (lambda m: print(m, file=sys.stderr)))(f"clmr sil: device scheduling: {problem}")
    return dev


def start_plant(cfg: RobotConfig, args: argparse.Namespace) -> Any:
    """What the runtime talks to; returns a handle with ``.port``, ``.snapshot()``, ``.stop()``.

    The seam for another plant behind a port path (e.g. the firmware on a simulated AVR).
    """
    if getattr(args, "firmware", False):
        if args.faults:
            raise ConfigError("--faults needs the SIL device's pty server (not available with --firmware)")
        from sim.device.pil_board import start_firmware_plant

        dcfg = device_config_for(cfg, initial=args.initial, disturbance=args.disturbance,
                                 realtime_priority=sil_priority(cfg, args.realtime),
                                 physics=getattr(args, "physics", None))
        return start_firmware_plant(dcfg)
    return launch(cfg, faults=args.faults, initial=args.initial, disturbance=args.disturbance,
                  realtime_priority=sil_priority(cfg, args.realtime), physics=getattr(args, "physics", None))


WEB_DIR = Path(__file__).resolve().parents[1] / "web"
ROBOT_ID = DEFAULT_ROBOT_ID  # the database layout's (protocol/database.py)
TELEMETRY_START_TIMEOUT_S = 15.0


# The monitoring page's Content-Security-Policy: its own scripts and styles only (no inline script,
# no eval), its data: favicon, and connections (fetch, EventSource) to the database's origin only.
# web/index.html carries the same policy as a meta tag whose connect-src is a default for static
# hosting (loopback, Firebase's hosts); a browser enforces both, so this header narrows it.
PAGE_CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
            "connect-src {connect}; base-uri 'none'; form-action 'none'; object-src 'none'; "
            "frame-ancestors 'none'")


def page_csp(db_url: str | None) -> str:
    """The page's policy for a database at ``db_url`` (None: no connection allowed yet)."""
    from urllib.parse import urlsplit

    parts = urlsplit(db_url or "")
    return PAGE_CSP.format(connect=f"{parts.scheme}://{parts.netloc}" if parts.netloc else "'none'")


def page_server(web_dir: str, port: int = 0, db_url: str | None = None) -> Any:
    """The monitoring page's static server on loopback, sending the page's Content-Security-Policy
    for the database at ``db_url`` (settable later as the server's ``db_url``). Quiet: the page's
    requests are not the demo's output, and a browser that drops a connection (a reload, a closed
    tab) is no error."""
    from functools import partial
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

    class QuietHandler(SimpleHTTPRequestHandler):
        server: PageServer  # the one it serves (annotation only)

        def log_message(self, *args: Any) -> None:
            pass

        def end_headers(self) -> None:
            self.send_header("Content-Security-Policy", page_csp(self.server.db_url))
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Referrer-Policy", "no-referrer")
            super().end_headers()

    class PageServer(ThreadingHTTPServer):
        daemon_threads = True
        db_url: str | None  # set below (annotation only)

        def handle_error(self, request: Any, client_address: Any) -> None:
            exc = sys.exc_info()[1]
            if isinstance(exc, (ConnectionResetError, BrokenPipeError, TimeoutError)):
                return
            print(f"sil: page server: {type(exc).__name__}: {exc} ({client_address[0]})", file=sys.stderr)

    server = PageServer(("127.0.0.1", port), partial(QuietHandler, directory=web_dir))
    server.db_url = db_url
    return server


def _serve_db_and_web(conn: Any, robot: str, web_dir: str | None) -> None:
    """Child process: the local Realtime Database and (if web/ exists) a static server for the page."""
    from sim.rtdb import start

    web = None
    origins: list[str] = []
    if web_dir:
        web = page_server(web_dir)
        threading.Thread(target=web.serve_forever, daemon=True).start()
        p = web.server_address[1]
        origins = [f"http://127.0.0.1:{p}", f"http://localhost:{p}"]
    # the page's own origin only (CORS); the loopback admin credential for the read-back tools
    # (firebase-admin's emulator mode), which no other web page can use: other origins get 403
    db = start(robots=[robot], port=0, allow_owner=True, cors_origins=origins)
    if web is not None:
        web.db_url = db.url       # the page's CSP: connections to this database only
    conn.send({"db_url": db.url, "device_token": db.device_token(robot), "reader_token": db.reader_token,
               "web_url": f"http://127.0.0.1:{web.server_address[1]}" if web else ""})
    try:
        conn.recv()  # until the parent says stop (or dies: EOFError)
    except (EOFError, OSError):
        pass
    if web is not None:
        web.shutdown()
    db.stop()


class TelemetryStack:
    """The telemetry path of the robot, on this machine: the ESP32 forwarder (host mode, its own
    process) reading the device's Serial1 pty and writing the local Realtime Database (a child
    process, with a static server for the monitoring page when ``web/`` exists)."""

    def __init__(self, telemetry_port: str, robot: str = ROBOT_ID):
        import multiprocessing

        from sim.rtdb.forwarder_process import start_forwarder

        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        web_dir = str(WEB_DIR) if (WEB_DIR / "index.html").exists() else None
        self._proc = ctx.Process(target=_serve_db_and_web, args=(child, robot, web_dir), daemon=True)
        self._proc.start()
        if not self._conn.poll(TELEMETRY_START_TIMEOUT_S):
            self._proc.kill()
            raise RuntimeError("the local Realtime Database did not start")
        info = self._conn.recv()
        self.db_url, self.web_url = info["db_url"], info["web_url"]
        self._reader_token = info["reader_token"]
        try:
            self.forwarder = start_forwarder(telemetry_port, self.db_url, info["device_token"], robot)
        except RuntimeError:
            self._stop_db()
            raise
        self.counters: dict[str, Any] = {}

    @property
    def page_url(self) -> str:
        """The monitoring page for this run (the reader token is fresh at every start, never stored)."""
        return f"{self.web_url}/#db={self.db_url}&auth={self._reader_token}" if self.web_url else ""

    def read(self, path: str) -> Any:
        """GET a database path with the reader token (for reports and tests)."""
        import json as _json
        import urllib.request

        with urllib.request.urlopen(f"{self.db_url}/{path}.json?auth={self._reader_token}", timeout=5) as r:
            return _json.loads(r.read())

    def _stop_db(self) -> None:
        try:
            self._conn.send("stop")
        except (OSError, EOFError):
            pass
        self._proc.join(5)
        if self._proc.is_alive():
            self._proc.kill()

    def stop_forwarder(self) -> dict[str, Any]:
        """Stop the forwarder (the run's telemetry is all in); the database and page stay up."""
        if not self.counters:
            self.counters = self.forwarder.stop()
        return self.counters

    def stop(self) -> dict[str, Any]:
        self.stop_forwarder()
        self._stop_db()
        return self.counters


def linger(seconds: float, tel: TelemetryStack | None, stream: Any) -> None:
    """``--linger``: the database and the page server stay up ``seconds`` after the run (Ctrl-C
    ends it early), so that the page shows the robot going stale."""
    if seconds <= 0:
        return
    if tel is None:
        print("clmr sil: --linger: no telemetry path was started, nothing to keep up", file=stream)
        return
    where = tel.page_url or tel.db_url
    print(f"clmr sil: lingering {seconds:g} s: the database and the monitoring page stay up "
          f"({where}); Ctrl-C ends it", file=stream, flush=True)
    try:
        time.sleep(seconds)
    except KeyboardInterrupt:
        pass


class DeviceClock:
    """The device's clock on this host's monotonic clock, from snapshot round trips.

    A snapshot taken between host times ``before`` and ``after`` that reads device time ``t`` bounds
    the offset ``host - device`` to ``[before - t, after - t]``; the intersection over all round
    trips tightens as the quickest ones come in (the device's clock is the host's monotonic clock
    from the device's own start, so the offset is constant)."""

    def __init__(self) -> None:
        self.lo, self.hi = -math.inf, math.inf

    def update(self, before_ns: int, after_ns: int, device_t: float) -> None:
        t_ns = device_t * 1e9
        self.lo, self.hi = max(self.lo, before_ns - t_ns), min(self.hi, after_ns - t_ns)

    def host_ns(self, device_t: float) -> int:
        return int(0.5 * (self.lo + self.hi) + device_t * 1e9)


def publish_true_pose(dev: Any, rospy: Any, frame: str, stop: threading.Event) -> None:
    """``--ros``: the plant's true pose on :data:`TRUE_POSE_TOPIC` at :data:`TRUE_POSE_HZ` until ``stop``,
    stamped with the plant's time on the ROS clock (for the ground truth of a test or a plot)."""
    from geometry_msgs.msg import PoseStamped

    from jetson.ros.ros_node import ros_time
    from jetson.runtime.nav.nav_odometry import yaw_quaternion
    from jetson.runtime.nav.nav_stamps import wall_ns

    pub = rospy.Publisher(TRUE_POSE_TOPIC, PoseStamped, queue_size=10)
    clock = DeviceClock()
    while not stop.wait(1.0 / TRUE_POSE_HZ):
        before = time.monotonic_ns()
        try:
            snap = dev.snapshot()
        except Exception:  # noqa: BLE001 - the device stopped: the run is ending
            return
        clock.update(before, time.monotonic_ns(), snap["t"])
        plant = snap["plant"]
        m = PoseStamped()
        m.header.stamp, m.header.frame_id = ros_time(rospy, wall_ns(clock.host_ns(plant["t"]))), frame
        m.pose.position.x, m.pose.position.y = plant["x"], plant["y"]
        q = m.pose.orientation
        q.x, q.y, q.z, q.w = yaw_quaternion(plant["theta"])
        pub.publish(m)


def start_ros(args: argparse.Namespace) -> Any:
    """``--ros``: the ROS node initialised and registered as the runtime's input: (rospy, its
    parameters); None without --ros."""
    if not args.ros:
        if args.ros_args:
            raise ConfigError(f"ROS arguments without --ros: {' '.join(args.ros_args)}")
        return None
    return start_ros_node(args.ros_args)


def device_report(dev: Any, runtime_summary: dict[str, Any], truth: TruthRecorder | None = None
                  ) -> dict[str, Any]:
    """Device-side facts for the summary: its watchdog trips, decoder counters and true pose; with
    ``truth`` (the plant's snapshots of the run), the true-pose figures (sim/truth.py: the summary's
    ``true_rmse_x`` etc., ``true_pose.csv``, ``/sil/true_pose`` in run.mcap)."""
    figures = report_truth(runtime_summary.get("run_folder"), truth.stop()) if truth is not None else {}
    try:
        snap = dev.snapshot()
    except Exception as exc:  # noqa: BLE001 - the demo still reports the runtime's side
        return {**figures, "device_error": str(exc)}
    fw = snap.get("firmware", {})
    plant = snap.get("plant", {})
    return {
        "device_watchdog_trips": fw.get("watchdog_trips", 0),
        "device_crc_errors": snap.get("decoder", {}).get("crc_errors", 0),
        "device_frames_rejected": sum(v for k, v in snap.get("decoder", {}).items()
                                      if k not in ("frames", "seq_gaps", "seq_lost")),
        "device_link": {"rx": snap.get("rx", {}), "tx": snap.get("tx", {})},
        "plant_final": {k: plant.get(k) for k in ("t", "x", "y", "theta", "v", "delta")},
        **figures,
    }


def main(args: argparse.Namespace) -> int:
    try:
        if not 0.0 <= args.linger <= 86400.0:
            raise ConfigError(f"--linger {args.linger:g}: allowed 0 .. 86400 s")
        overrides = overrides_from_args(args)
        if args.ros:
            overrides.setdefault("reference", {})["source"] = "ros"
        cfg = load_robot_config(args.config, args.controller, overrides)
        sil = sil_overrides(sil_priority(cfg, args.realtime))
        if args.mocap and not cfg.runtime.pose_filter.fix_udp_port:  # the fixes' port: a free one
            sil["pose_filter"] = {"fix_udp_port": free_udp_port(cfg.runtime.pose_filter.fix_udp_bind)}
        cfg = robot_config(cfg.doc, args.controller, sil)
        runtime_rates(cfg.runtime)  # keys at odds are an error before the device starts
        ros = start_ros(args)
        dev = start_plant(cfg, args)
    except ConfigError as exc:
        print(f"clmr sil: config error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # no rospy, no ROS master (jetson.ros.ros_node.RosUnavailable)
        print(f"clmr sil: {exc}", file=sys.stderr)
        return 1
    truth_stop = threading.Event()
    if ros is not None and getattr(args, "firmware", False):
        print(f"clmr sil: --firmware: no {TRUE_POSE_TOPIC} (the simulated board keeps no host-time clock)",
              file=sys.stderr)
    elif ros is not None:
        rospy, params = ros
        threading.Thread(target=publish_true_pose, args=(dev, rospy, params.odom_frame, truth_stop),
                         name="sil-true-pose", daemon=True).start()
    info = sys.stderr if args.json else sys.stdout
    tel = None
    truth = TruthRecorder(dev).start()  # the plant's pose on the MCU clock, for the summary
    pf = cfg.runtime.pose_filter
    mocap_sender = None
    if args.mocap:
        try:
            mocap_sender = mocap.MocapSender(dev, (pf.fix_udp_bind, pf.fix_udp_port), args.mocap,
                                             args.mocap_latency_ms * 1e-3, args.mocap_noise_mm * 1e-3).start()
        except ValueError as exc:
            dev.stop()
            print(f"clmr sil: --mocap: {exc}", file=sys.stderr)
            return 2
    try:
        print(f"SIL device on {dev.port} (Serial1 relay: {dev.telemetry_port})", file=info)
        if not args.no_telemetry:
            try:
                tel = TelemetryStack(dev.telemetry_port)
            except (RuntimeError, OSError, ImportError) as exc:  # the demo's main job goes on without it
                print(f"clmr sil: telemetry path not started ({exc}); running without it", file=sys.stderr)
        if tel is not None:
            print(f"Realtime Database on {tel.db_url} (robot {ROBOT_ID}); ESP32 forwarder on the relay",
                  file=info)
            if tel.page_url:
                print(f"monitoring page: {tel.page_url}", file=info)

        def extra(summary: dict[str, Any]) -> dict[str, Any]:
            out = device_report(dev, summary, truth)
            if mocap_sender is not None:
                out["mocap"] = mocap_sender.stop()
            if tel is not None:
                out["telemetry"] = {"database": tel.db_url, "forwarder": tel.stop_forwarder()}
            return out

        code = execute(cfg, dev.port, args, "sil", extra_from=extra)
        dev.stop()
        linger(args.linger, tel, info)
    finally:
        truth.stop()
        if mocap_sender is not None:
            mocap_sender.stop()
        truth_stop.set()
        if tel is not None:
            tel.stop()
        dev.stop()
        if ros is not None:
            ros[0].signal_shutdown("clmr sil: the run ended")
    return code
