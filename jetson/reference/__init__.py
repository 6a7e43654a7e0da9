"""Reference trajectories and the pose-tracking law.

Usage::

    from jetson.reference import make_trajectory, track, TrackingGains
    traj = make_trajectory("circle")          # circle | lemniscate | line-turn (wheelbase L=0.2)
    ref = traj.sample(t)                      # RefSample: t, x, y, theta, v, delta, omega (= δ̇_r),
                                              #   theta_dot, v_dot, omega_dot (ẇ_r = (v_dot, omega_dot))
    ref_c = track(ref, x, y, theta, delta)    # tracking mode: (v, omega) corrected from the pose

A path through user waypoints: ``waypoint_path([(0, 0), (2, 0), (2, 2)], speed=0.6)``.
"""

from __future__ import annotations

import math

from jetson.reference.paths import (
    WHEELBASE,
    Circle,
    Lemniscate,
    ReferencePath,
    Trajectory,
    Waypoints,
    line_turn,
    waypoint_path,
)
from jetson.reference.sample import RefSample, sample_from_derivatives
from jetson.reference.tracking import TrackingGains, pose_error, track, track_velocities, wrap_angle

TRAJECTORIES = ("circle", "lemniscate", "line-turn")  # named paths; "waypoints" also needs a point list


def make_trajectory(name: str, L: float = WHEELBASE, waypoints=None, speed: float | None = None,
                    blend: float = 1.0) -> Trajectory:
    """Trajectory ``name`` (one of :data:`TRAJECTORIES`, or ``"waypoints"``) for wheelbase ``L``.

    ``speed`` (m/s) is the path's top speed; ``None`` keeps the path's own (Eq. 58's circle 0.6 m/s,
    the lemniscate 0.53 m/s, the waypoint paths 0.6 m/s). The shape stays: a faster circle or
    lemniscate runs at a higher rate ``c``. ``waypoints`` (a sequence of ``(x, y)``) and ``blend``
    apply to ``"waypoints"``.
    """
    if speed is not None and not (math.isfinite(speed) and speed > 0.0):
        raise ValueError(f"trajectory speed must be a positive number of m/s, not {speed!r}")
    if name == "waypoints":
        if not waypoints:
            raise ValueError("trajectory 'waypoints' needs at least 2 waypoints")
        return waypoint_path(waypoints, speed=speed or 0.6, blend=blend, L=L)
    if name == "circle":
        c = Circle(L=L)  # |v| = R c all round
        return c if speed is None else Circle(radius=c.radius, rate=speed / c.radius, L=L)
    if name == "lemniscate":
        g = Lemniscate(L=L)  # |v| peaks at the crossing: A c sqrt(2)
        return g if speed is None else Lemniscate(size=g.size, rate=speed / (g.size * math.sqrt(2.0)), L=L)
    if name == "line-turn":
        return line_turn(L=L, speed=speed or 0.6)
    raise ValueError(f"unknown trajectory {name!r} (choose from {', '.join(TRAJECTORIES)})")


__all__ = ["Circle", "Lemniscate", "RefSample", "ReferencePath", "TRAJECTORIES", "TrackingGains",
           "Trajectory", "Waypoints", "line_turn", "make_trajectory", "pose_error", "sample_from_derivatives",
           "track", "track_velocities", "waypoint_path", "wrap_angle"]
