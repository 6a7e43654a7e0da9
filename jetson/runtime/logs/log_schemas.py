"""The channels of a run's MCAP log: topics, schemas and JSON encodings, one definition.

Every channel is JSON-encoded (``message_encoding = "json"``) with a JSON Schema (``jsonschema``).
Poses, the transform, the reference path and the supervisor's events use Foxglove's well-known
schemas (``foxglove.PoseInFrame``, ``foxglove.FrameTransform``, ``foxglove.SceneUpdate`` with a
``foxglove.LinePrimitive``, ``foxglove.Log``), which Foxglove recognises by schema name: the 3D,
Log and Plot panels show them without set-up. Those schemas are Foxglove's own, pinned in
``foxglove/schemas/`` beside this module (github.com/foxglove/schemas, ``schemas/jsonschema``, with
its MIT licence; the commit is in that folder's README) and stored in the file as they are. The
numeric series are flat ``clmr.*`` records whose field names are the ``cycles.csv`` columns
(:mod:`jetson.runtime.control_loop.cycle`).

A value that is not a finite number (NaN while the link is down or disarmed, an infinity): on a
``clmr.*`` channel it is written as JSON ``null`` (their schemas allow it: a message every
cycle). Foxglove's schemas want numbers, so a per-cycle ``foxglove.*`` message that would hold
one is not written at all (:attr:`Channel.whole`): ``/pose`` and ``/tf`` only while there is an
estimate, ``/pose/reference`` only while there is a reference with a heading (never in a
telemetry export, which carries no ``theta_r``: its ``/path/reference`` is the reference's
positions instead). Foxglove keeps showing the last pose and transform through the gap; the
``clmr.*`` channels show it as ``null``.

Used by the runtime's run log (:mod:`jetson.runtime.logs.mcap_log`) and by ``clmr telemetry export
--format mcap``, which fill the same channels from different sources.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any, NamedTuple, get_type_hints

from jetson.reference import wrap_angle
from jetson.runtime.control_loop.cycle import CycleRecord
from jetson.runtime.control_loop.supervisor import LATCHED, RECOVERABLE
from jetson.runtime.mcu_link.link import LinkStats
from jetson.runtime.nav.nav_odometry import yaw_quaternion
from jetson.runtime.nav.nav_stamps import split_ns
from protocol.codec import DecoderStats

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
WORLD_FRAME = "odom"  # REP-103: the fixed frame the trajectory and the estimated pose are in
ROBOT_FRAME = "base_link"
NULL = "null"

# -- Foxglove's schemas (schemas/jsonschema of github.com/foxglove/schemas, pinned here) --------------

FOXGLOVE_SCHEMAS = Path(__file__).resolve().parent / "foxglove" / "schemas"


def foxglove_schema(name: str) -> dict:
    """Foxglove's published JSON Schema ``foxglove.<name>``, as pinned in :data:`FOXGLOVE_SCHEMAS`."""
    path = FOXGLOVE_SCHEMAS / f"{name}.json"
    with path.open(encoding="utf-8") as fh:
        schema = json.load(fh)
    if not isinstance(schema, dict) or schema.get("title") != f"foxglove.{name}":
        raise ValueError(f"{path}: not the schema foxglove.{name}")
    return schema


POSE_IN_FRAME = foxglove_schema("PoseInFrame")
FRAME_TRANSFORM = foxglove_schema("FrameTransform")
SCENE_UPDATE = foxglove_schema("SceneUpdate")
LOG = foxglove_schema("Log")
FOXGLOVE = (POSE_IN_FRAME, FRAME_TRANSFORM, SCENE_UPDATE, LOG)  # every foxglove.* schema the log uses
_PRIMITIVES = ("arrows", "cubes", "spheres", "cylinders", "triangles", "texts", "models")  # always empty here
INFO, WARNING, ERROR = 2, 3, 4  # foxglove.LogLevel
_NUMBER = {"type": ["number", "null"]}  # a clmr.* field: null when the cycle has no value


def _schema(title: str, description: str, properties: dict) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": properties}


# -- encoding --------------------------------------------------------------------------------------


def number_text(v: Any) -> str:
    """A JSON number for ``v``; ``null`` for NaN, an infinity, None or anything not a real number."""
    kind = v.__class__
    if kind is float:  # the common case first (a hot path: about 40 values per cycle)
        return float.__repr__(v) if v - v == 0.0 else NULL
    if kind is int:
        return int.__repr__(v)
    if isinstance(v, numbers.Integral):
        return int.__repr__(int(v))  # bool -> 1/0; numpy's integers
    if not isinstance(v, numbers.Real):  # None, a string (even "1.5"), a container
        return NULL
    f = float(v)  # a float subclass, numpy's floats
    return float.__repr__(f) if f - f == 0.0 else NULL


stamp = split_ns  # ``(sec, nsec)`` of a time in ns since the Unix epoch (Foxglove's ``time``)


def _quat_z_w(theta: float) -> tuple[float, float]:
    """The z and w of the yaw quaternion (NaN if ``theta`` is not finite)."""
    return yaw_quaternion(theta)[2:] if math.isfinite(theta) else (math.nan, math.nan)


class Channel(NamedTuple):
    """One per-cycle channel: what it reads (``columns``, by name), how it renders them."""

    topic: str
    schema: dict  # its "title" is the schema name
    columns: tuple[str, ...]  # the values it reads, cycles.csv column names
    template: str  # %-template: sec, nsec (if ``stamped``), then the values ``derive`` returns
    stamped: bool = False
    derive: Callable[..., Sequence[float]] | None = None  # column values -> template values
    # a foxglove.* schema wants numbers: no message for a cycle with a value that is not a finite
    # number (:meth:`message`); False (clmr.*): every cycle, ``null`` for such a value
    whole: bool = False

    def texts(self, values: Sequence[Any]) -> tuple[str, ...]:
        """The template values as JSON text from the ``columns`` values (non-finite: ``null``)."""
        if self.derive is not None:
            try:
                values = self.derive(*values)
            except (TypeError, ValueError):  # a value that is not a number: every derived one is null
                values = (None,) * self.template.count("%s")
        return tuple(map(number_text, values))

    def encode(self, values: Sequence[Any], sec: int = 0, nsec: int = 0) -> bytes:
        """The JSON message of one cycle from its ``columns`` values (non-finite: ``null``, even on a
        :attr:`whole` channel: see :meth:`message`)."""
        return self.render(self.texts(values), sec, nsec)

    def message(self, values: Sequence[Any], sec: int = 0, nsec: int = 0) -> bytes | None:
        """As :meth:`encode`, but None (no message this cycle) on a :attr:`whole` channel when a value
        would be ``null``."""
        texts = self.texts(values)
        if self.whole and NULL in texts:
            return None
        return self.render(texts, sec, nsec)

    def render(self, texts: tuple[str, ...], sec: int = 0, nsec: int = 0) -> bytes:
        """The JSON message from the template values already as JSON text (:func:`number_text`)."""
        return (self.template % ((sec, nsec) + texts if self.stamped else texts)).encode()


_TYPES = {float: ["number", "null"], int: ["integer", "null"]}


def record_channel(topic: str, title: str, description: str, columns: Sequence[str]) -> Channel:
    """A flat record of cycles.csv columns (field names = column names; types from CycleRecord)."""
    kinds = get_type_hints(CycleRecord)
    props = {c: {"type": _TYPES[kinds[c]]} for c in columns}
    template = "{" + ",".join(f'"{c}":%s' for c in columns) + "}"
    return Channel(topic, _schema(title, description, props), tuple(columns), template)


def _pose_values(x: float, y: float, theta: float) -> tuple[float, float, float, float]:
    return (x, y) + _quat_z_w(theta)


def pose_channel(topic: str, columns: tuple[str, str, str]) -> Channel:
    template = ('{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"' + WORLD_FRAME + '","pose":{"position":'
                '{"x":%s,"y":%s,"z":0.0},"orientation":{"x":0.0,"y":0.0,"z":%s,"w":%s}}}')
    return Channel(topic, POSE_IN_FRAME, columns, template, True, _pose_values, whole=True)


def _tracking_errors(x, y, theta, x_r, y_r, theta_r, e_v, e_omega, s_v, s_omega) -> tuple:
    """Pose error robot minus reference in the world frame (the summary's RMSE axes), e_θ wrapped."""
    return x - x_r, y - y_r, wrap_angle(theta - theta_r), e_v, e_omega, s_v, s_omega


TRACKING_FIELDS = ("e_x", "e_y", "e_theta", "e_v", "e_omega", "s_v", "s_omega")
TRACKING = Channel(
    "/tracking",
    _schema("clmr.TrackingError", "Pose error x - x_r, y - y_r (world frame, m), theta - theta_r wrapped "
            "(rad); e = w - w_r (Eq. 22); sliding variables s (Eq. 24)",
            {k: dict(_NUMBER) for k in TRACKING_FIELDS}),
    ("x", "y", "theta", "x_r", "y_r", "theta_r", "e_v", "e_omega", "s_v", "s_omega"),
    "{" + ",".join(f'"{k}":%s' for k in TRACKING_FIELDS) + "}", False, _tracking_errors)

TRANSFORM = Channel(
    "/tf", FRAME_TRANSFORM, ("x", "y", "theta"),
    '{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":"' + WORLD_FRAME + '","child_frame_id":"'
    + ROBOT_FRAME + '","translation":{"x":%s,"y":%s,"z":0.0},"rotation":{"x":0.0,"y":0.0,"z":%s,"w":%s}}',
    True, _pose_values, whole=True)

CYCLE_CHANNELS: tuple[Channel, ...] = (
    pose_channel("/pose", ("x", "y", "theta")),
    pose_channel("/pose/reference", ("x_r", "y_r", "theta_r")),
    TRANSFORM,
    record_channel("/state", "clmr.State", "Run and reference time (s), mode (protocol.RunMode), armed, "
                   "the estimated state", ("t", "t_ref", "mode", "armed", "x", "y", "theta", "v", "omega",
                                           "delta")),
    record_channel("/reference", "clmr.Reference", "Reference pose at the measurement's time, the "
                   "velocities tracked (tracking law included) and the nominal ones",
                   ("x_r", "y_r", "theta_r", "v_r", "omega_r", "v_n", "omega_n")),
    TRACKING,
    record_channel("/control", "clmr.Control", "Eq. 57 efforts after the actuator limits (drive N, "
                   "steering N m), PWM duties sent (fraction of full scale, -1..1), adaptive gains k1, k2 "
                   "(Eq. 33) and the bound estimate eps_hat (Eq. 34)",
                   ("torque_drive", "torque_steer", "duty_drive", "duty_steer", "k1_v", "k1_omega", "k2_v",
                    "k2_omega", "eps_hat")),
    record_channel("/loop", "clmr.LoopTiming", "Wake error, compute time, feedback age, command->feedback "
                   "latency (us); missed deadlines so far",
                   ("period_error_us", "compute_us", "feedback_age_us", "cmd_latency_us", "missed")),
    record_channel("/link", "clmr.Link", "Sequence numbers of the command sent and of the feedback "
                   "samples (the estimator's count); the newest Feedback's own seq and MCU time (us, "
                   "micros() at its sample); the MCU's battery (V), status and fault bits",
                   ("cmd_seq", "fb_seq", "feedback_seq", "mcu_time_us", "battery_v", "status", "faults")),
    record_channel("/pose/covariance", "clmr.PoseCovariance", "The fused pose's variances: x, y (m^2), "
                   "theta (rad^2) (null: the odometry alone, no pose filter engaged)",
                   ("var_x", "var_y", "var_theta")),
)

# -- the channels that are not one message per cycle -------------------------------------------------

LINK_COUNTERS_TOPIC = "/link/counters"
LINK_COUNTERS_HZ = 10.0  # the link manager's and the decoder's counters, sampled this often


def int_fields(cls: type) -> tuple[str, ...]:
    """The names of a dataclass's ``int`` fields (annotations as strings or as types alike)."""
    hints = get_type_hints(cls)
    return tuple(f.name for f in fields(cls) if hints[f.name] is int)


LINK_STATS_COUNTERS = int_fields(LinkStats)
DECODER_COUNTERS = tuple(f.name for f in fields(DecoderStats))
LINK_COUNTERS = LINK_STATS_COUNTERS + DECODER_COUNTERS
LINK_COUNTERS_SCHEMA = _schema("clmr.LinkCounters", "The link manager's and the frame decoder's counters "
                               "(jetson.runtime.mcu_link.link.LinkStats, protocol.codec.DecoderStats)",
                               {k: {"type": "integer"} for k in LINK_COUNTERS})
_COUNTERS_TEMPLATE = "{" + ",".join(f'"{k}":%s' for k in LINK_COUNTERS) + "}"


def counters_message(values: Sequence[int]) -> bytes:
    """One ``/link/counters`` message (values in :data:`LINK_COUNTERS` order)."""
    return (_COUNTERS_TEMPLATE % tuple(map(number_text, values))).encode()


EVENTS_TOPIC = "/events"
EVENT_SOURCE = "supervisor"


def event_level(mode: str, reason: str) -> int:
    """foxglove.LogLevel of a supervisor event: ERROR for a trip or an e-stop, WARNING for a
    recoverable stop, INFO otherwise (arming, idle)."""
    if mode in ("tripped", "estop") or reason in LATCHED:
        return ERROR
    return WARNING if reason in RECOVERABLE else INFO


def event_message(ns: int, mode: str, reason: str) -> bytes:
    """One ``/events`` message (foxglove.Log): ``mode=tripped reason=speed_limit``."""
    sec, nsec = stamp(ns)
    return json.dumps({"timestamp": {"sec": sec, "nsec": nsec}, "level": event_level(mode, reason),
                       "message": f"mode={mode} reason={reason}", "name": EVENT_SOURCE, "file": "",
                       "line": 0}, separators=(",", ":")).encode()


PATH_TOPIC = "/path/reference"
PATH_ENTITY = "reference_path"
PATH_COLOR = {"r": 0.2, "g": 0.6, "b": 1.0, "a": 1.0}
PATH_THICKNESS_M = 0.02


def path_message(ns: int, points: Sequence[tuple[float, float]]) -> bytes:
    """One ``/path/reference`` message: a foxglove.SceneUpdate with the path as a LINE_STRIP in the
    world frame (points with a non-finite coordinate left out)."""
    sec, nsec = stamp(ns)
    pts = [{"x": float(x), "y": float(y), "z": 0.0} for x, y in points
           if math.isfinite(x) and math.isfinite(y)]
    identity = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    line = {"type": 0, "pose": identity, "thickness": PATH_THICKNESS_M, "scale_invariant": False,
            "points": pts, "color": PATH_COLOR, "colors": [], "indices": []}
    entity = {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": WORLD_FRAME, "id": PATH_ENTITY,
              "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [], "lines": [line],
              **{name: [] for name in _PRIMITIVES}}
    return json.dumps({"deletions": [], "entities": [entity]}, separators=(",", ":")).encode()


def schema_bytes(schema: Mapping[str, Any]) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()
