"""``clmr sim``: simulate one closed-loop scenario, or a batch of seeds, and print its metrics."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

from jetson.config import ConfigError, from_mapping, to_mapping
from jetson.control import NAMES, gains_from_mapping
from jetson.reference import TRAJECTORIES, make_trajectory
from sim.actuator import PLANT_KEYS, parse_plant
from sim.disturbance import CHANNELS
from sim.metrics import CHANNEL_KEYS, CONTROL_KEYS, KEYS, median_summary
from sim.scenario import ACTUATORS, MODES, SCENARIOS, ScenarioConfig, load_scenario


def configure(parser: argparse.ArgumentParser) -> None:
    d = ScenarioConfig()
    parser.add_argument("--controller", choices=NAMES, default=None, help=f"default {d.controller}")
    parser.add_argument(
        "--trajectory", choices=TRAJECTORIES + ("waypoints",), default=None, help=f"default {d.trajectory}"
    )
    parser.add_argument(
        "--waypoints",
        default=None,
        metavar="X,Y;X,Y;...",
        help="waypoints of --trajectory waypoints, e.g. '0,0;3,0;3,3;0,3'",
    )
    parser.add_argument(
        "--mode",
        choices=MODES,
        default=None,
        help="paper: reference velocities straight to the controller; "
        f"tracking: pose-tracking outer loop corrects them (default {d.mode})",
    )
    parser.add_argument("--scenario", choices=SCENARIOS, default=None, help=f"default {d.scenario}")
    parser.add_argument(
        "--disturbance-channels",
        dest="channels",
        choices=CHANNELS,
        default=None,
        help=f"both: literal Sec. 4.2 reading; drive: drive channel only (default {d.channels})",
    )
    parser.add_argument(
        "--rate",
        default=None,
        help="'continuous' (controller per RK4 stage) or a rate in Hz (zero-order hold); default "
        + ("continuous" if d.rate_hz == 0 else f"{d.rate_hz:g}"),
    )
    parser.add_argument("--dt", type=float, default=None, help=f"RK4 step in s (default {d.dt:g})")
    parser.add_argument("--duration", type=float, default=None,
                        help=f"simulated time in s (default {d.duration:g})")
    parser.add_argument("--seed", type=int, default=None, help=f"disturbance seed (default {d.seed})")
    parser.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="run N seeds (seed .. seed+N-1) as one vectorised batch; report medians",
    )
    parser.add_argument("--speed", type=float, default=None, metavar="V",
                        help="reference speed in m/s (circle v = R c, lemniscate peak, waypoint path speed)")
    parser.add_argument("--radius", type=float, default=None, metavar="R",
                        help="circle radius (lemniscate half width) in m")
    parser.add_argument("--actuator", choices=ACTUATORS, default=None,
                        help="motor: the H-bridge + DC motor models between controller and plant, torque "
                        f"clamps from them, reference capped to the motors' speed (default {d.actuator})")
    parser.add_argument("--battery-v", dest="battery_v", type=float, default=None, metavar="V",
                        help=f"battery voltage of the motor models (default {d.battery_v:g})")
    parser.add_argument("--encoder-cpr", dest="encoder_cpr", type=int, default=None, metavar="N",
                        help="quantised encoders (counts per motor revolution) feeding the controller")
    parser.add_argument("--noise", type=float, default=None, metavar="SCALE",
                        help="measurement noise at SCALE x the default std ([scenario.noise])")
    parser.add_argument("--delay-ms", dest="delay_ms", type=float, default=None, metavar="D",
                        help="transport delay from measurement to applied input, ms")
    parser.add_argument("--plant", default=None, metavar="KEY=SCALE,...",
                        help=f"plant parameters x SCALE, keys {', '.join(PLANT_KEYS)}")
    parser.add_argument("--gain-bound", dest="gain_bound", choices=("auto", "off"), default=None,
                        help="K̂1 bound for the sample rate and delay with --rate HZ "
                        f"(default {d.gain_bound}; off: the paper's law)")
    parser.add_argument("--predictor", choices=("auto", "off"), default=None,
                        help="auto: with --delay-ms (or encoders) the controller acts on the state predicted "
                        f"for when its command takes effect (default {d.predictor}; off: the measured state)")
    parser.add_argument(
        "--config", default=None, help="TOML file with [scenario] (ScenarioConfig keys) and [gains] tables"
    )
    parser.add_argument("--physics", choices=("model", "mujoco"), default="model",
                        help="the plant: model (the CLMR model, RK4) or mujoco (the SIL device's car on "
                        "contact friction, the physics extra: one sampled run, tracking mode, motors)")
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    parser.add_argument("--plot", default=None, metavar="DIR", help="write PNG figures of the run to DIR")


def _scenario_from_args(args) -> tuple:
    over = {}
    for name in ("controller", "trajectory", "mode", "scenario", "channels", "dt", "duration", "seed",
                 "speed", "radius", "actuator", "battery_v", "encoder_cpr", "noise", "delay_ms",
                 "gain_bound", "predictor"):
        val = getattr(args, name)
        if val is not None:
            over[name] = val
    if args.plant is not None:
        over["plant"] = parse_plant(args.plant)
    if args.waypoints is not None:
        over["waypoints"] = _parse_waypoints(args.waypoints)
    if args.rate is not None:
        if args.rate == "continuous":
            over["rate_hz"] = 0.0
        else:
            try:
                over["rate_hz"] = float(args.rate)
            except ValueError:
                raise ConfigError(
                    f"--rate must be 'continuous' or a number of Hz, got {args.rate!r}"
                ) from None
            if over["rate_hz"] <= 0:
                raise ConfigError("--rate in Hz must be > 0")
    if args.config:
        cfg, gains = load_scenario(args.config, **over)
    else:
        cfg, gains = from_mapping(ScenarioConfig, over, "scenario"), None
    cfg.hold_steps  # noqa: B018  (raises a clear error if the rate does not divide the step)
    if cfg.realistic and cfg.rate_hz <= 0 and getattr(args, "physics", "model") != "mujoco":
        raise ConfigError("--actuator motor, --encoder-cpr, --noise and --delay-ms need --rate HZ "
                          "(a sampled controller)")
    steps = cfg.delay_ms * 1e-3 / cfg.dt
    if abs(steps - round(steps)) > 1e-6:
        raise ConfigError(f"--delay-ms {cfg.delay_ms:g} is not a whole number of steps dt={cfg.dt:g}")
    try:  # a bad waypoint list fails here, with its reason, not inside the run
        make_trajectory(
            cfg.trajectory, L=cfg.robot.L, waypoints=cfg.waypoints, speed=cfg.path_speed, blend=cfg.path_blend
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"trajectory {cfg.trajectory!r}: {exc}") from None
    if gains is not None:
        gains = gains_from_mapping(cfg.controller, gains, "gains")
    if args.seeds is not None and args.seeds < 1:
        raise ConfigError("--seeds must be >= 1")
    return cfg, gains


def _parse_waypoints(text: str) -> tuple:
    try:
        pts = tuple(tuple(float(c) for c in p.split(",")) for p in text.split(";") if p.strip())
    except ValueError:
        raise ConfigError(f"--waypoints: expected 'x,y;x,y;...', got {text!r}") from None
    if len(pts) < 2 or any(len(p) != 2 or not all(map(math.isfinite, p)) for p in pts):
        raise ConfigError(f"--waypoints: need at least 2 finite 'x,y' pairs, got {text!r}")
    return pts


# options of the model engine that do not apply to the MuJoCo car (sim/physics/closed_loop.py), by the
# ScenarioConfig key they set; and the values that contradict its sampled, tracking, motor-driven loop
MUJOCO_REFUSED = {"dt": "--dt", "battery_v": "--battery-v", "encoder_cpr": "--encoder-cpr",
                  "noise": "--noise", "delay_ms": "--delay-ms"}
MUJOCO_VALUES = {"mode": ("mode", "--mode paper"), "actuator": ("actuator", "--actuator ideal"),
                 "rate_hz": ("rate", "--rate continuous")}  # key: (its option's dest, the refused value)


def mujoco_refusals(args, cfg: ScenarioConfig) -> list[str]:
    """What ``--physics mujoco`` cannot do of this command line and ``--config`` file, by option."""
    from jetson.config import load_toml
    from sim.physics.closed_loop import CONTRADICTED, refused_in_table

    bad = [opt for key, opt in MUJOCO_REFUSED.items() if getattr(args, key, None) is not None]  # dest = key
    bad += [opt for key, (dest, opt) in MUJOCO_VALUES.items()
            if getattr(args, dest, None) is not None and getattr(cfg, key) == CONTRADICTED[key]]
    if args.config:
        bad += refused_in_table(dict(load_toml(args.config).get("scenario", {})))
    if args.seeds is not None:
        bad.append("--seeds")
    return bad


def main(args) -> int:
    from sim.engine import simulate

    try:
        cfg, gains = _scenario_from_args(args)
        refused = mujoco_refusals(args, cfg) if args.physics == "mujoco" else []
        if refused:
            raise ConfigError(f"--physics mujoco: {', '.join(refused)} cannot apply (one sampled run of "
                              "the car, its own body, battery and step, its true state tracked through its "
                              "motors; it takes --controller, --trajectory, --waypoints, --duration, "
                              "--speed, --radius, --rate HZ, --gain-bound, --plant, --scenario, "
                              "--disturbance-channels, --seed)")
        if args.physics == "mujoco":
            from sim.physics.factory import require_engine

            require_engine("mujoco")
    except (ConfigError, ValueError) as exc:
        print(f"clmr sim: {exc}", file=sys.stderr)
        return 2
    if args.physics == "mujoco":
        from sim.physics.closed_loop import simulate_mujoco

        res = simulate_mujoco(cfg, gains=gains, record=bool(args.plot))
        cfg = res.config
        out = dict(res.metrics)
        out["physics"] = "mujoco"
    elif args.seeds:
        seeds = list(range(cfg.seed, cfg.seed + args.seeds))
        res = simulate(cfg, seeds=seeds, gains=gains)
        out = median_summary(res.metrics)
        out["per_seed"] = res.metrics
        out["seeds"] = seeds
    else:
        res = simulate(cfg, gains=gains, record=bool(args.plot))
        out = dict(res.metrics)
    out["config"] = to_mapping(cfg)
    out["wall_s"] = round(res.wall_s, 3)
    if args.plot:
        from sim.plots import plot_run

        run = (
            res
            if not args.seeds
            else simulate(dataclasses.replace(cfg, seed=seeds[0]), gains=gains, record=True)
        )
        for path in plot_run(run, Path(args.plot)):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        json.dump(out, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        _print_human(cfg, out, bool(args.seeds))
    return 0


def _print_human(cfg: ScenarioConfig, out: dict, batch: bool) -> None:
    rate = "continuous" if cfg.rate_hz == 0 else f"{cfg.rate_hz:g} Hz ZOH"
    print(
        f"{cfg.controller} | {cfg.trajectory} | {cfg.mode} | {cfg.scenario} ({cfg.channels}) | {rate} | "
        f"dt {cfg.dt:g} s | {cfg.duration:g} s" + (f" | median of {len(out['seeds'])} seeds" if batch else "")
    )
    if out.get("physics") == "mujoco":
        print("  plant: the MuJoCo car (sim/physics/), driven through the motor models; [device] defaults "
              "(friction, pack)")
    elif cfg.realistic:
        print(f"  actuator {cfg.actuator} ({cfg.battery_v:g} V) | encoders {cfg.encoder_cpr or 'exact'} | "
              f"noise x{cfg.noise:g} | delay {cfg.delay_ms:g} ms")
    for key in KEYS + CONTROL_KEYS + tuple(k for k in CHANNEL_KEYS if k in out):
        val = out[key]
        text = (
            "never"
            if val is None and key == "convergence_time"
            else ("n/a" if val is None else (str(val) if isinstance(val, bool) else f"{val:.6g}"))
        )
        print(f"  {key:<25} {text}")
    print(f"  {'wall time':<25} {out['wall_s']} s")
