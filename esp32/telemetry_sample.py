"""One telemetry sample: TelemetryState + TelemetryControl of the same index, merged and packed.

The two halves come from the decoder (``clmr_protocol``) as dicts. A sample is kept packed in
``SAMPLE_BYTES`` bytes (the backlog holds many of them on a device with little RAM) and becomes a
database record (the sample keys of the agreed layout, SI units) only when it is sent.
Runs on MicroPython and CPython: no f-strings, no dataclasses, no typing at run time.
"""

import struct

import clmr_protocol as P
import db_layout as L

STATE_FIELDS = P.MESSAGES[P.TYPE_IDS["TelemetryState"]][3][2:]      # x ... omega_r, duty_drive, duty_steer
CONTROL_FIELDS = P.MESSAGES[P.TYPE_IDS["TelemetryControl"]][3][1:]  # e_v ... faults, mode, reason
_STATE_CODES = P.MESSAGES[P.TYPE_IDS["TelemetryState"]][1][3:]
# presence bits, sample index, t_ms, the other state fields, then the control fields in table order
_FORMAT = "<BII" + _STATE_CODES + P.MESSAGES[P.TYPE_IDS["TelemetryControl"]][1][2:]
SAMPLE_BYTES = struct.calcsize(_FORMAT)
HAS_STATE = 1
HAS_CONTROL = 2
_ARMED = P.STATUS["ARMED"]
_ESTOP = P.STATUS["ESTOP"]
_INF = float("inf")
_ZERO_CONTROL = tuple(0 for _ in CONTROL_FIELDS)
_ZERO_STATE = tuple(0.0 if code == "f" else 0 for code in _STATE_CODES)
# wire field -> (record key, divisor): the record's SI units (V; duties as fractions, -1..1, as the
# runtime's cycles.csv), where the wire has mV and whole percent
SCALED = {"battery_mv": ("battery_v", 1000.0), "duty_drive": ("duty_drive", 100.0),
          "duty_steer": ("duty_steer", 100.0)}


def key(index):
    """Database key of a sample index: zero-padded (``orderBy="$key"`` pages; db_layout.SAMPLE_KEY)."""
    return L.SAMPLE_KEY % index


def pack(state, control):
    """Pack the two decoded halves (either may be None) of one sample."""
    first = state if state is not None else control
    flags = (HAS_STATE if state is not None else 0) | (HAS_CONTROL if control is not None else 0)
    s = tuple(state[k] for k in STATE_FIELDS) if state is not None else _ZERO_STATE
    c = tuple(control[k] for k in CONTROL_FIELDS) if control is not None else _ZERO_CONTROL
    t_ms = state["t_ms"] if state is not None else 0
    return struct.pack(_FORMAT, flags, first["sample"], t_ms, *(s + c))


def index_of(packed):
    return struct.unpack_from("<I", packed, 1)[0]


def _number(value):
    """A JSON-safe number, or None for NaN and infinities (Firebase stores no such value)."""
    if value != value or value == _INF or value == -_INF:
        return None
    if isinstance(value, float):
        return float("%.8g" % value)       # 8 significant digits: within f32 precision
    return value


def _put(out, names, values):
    """The fields ``names`` = ``values`` into ``out`` (scaled as :data:`SCALED` says); returns how
    many were left out as non-finite."""
    dropped = 0
    for name, value in zip(names, values):
        number = _number(value)
        if number is None:
            dropped += 1
        elif name in SCALED:
            key, divisor = SCALED[name]
            out[key] = value / divisor
        else:
            out[name] = number
    return dropped


def record(packed):
    """The database record of a packed sample and the number of fields left out as non-finite.

    Keys (agreed layout): i, t (s), the state fields with the duties as fractions (-1..1) instead of
    percent, the control fields with battery_v (V) instead of battery_mv (mode and reason stay
    RunMode and StopReason codes), armed and estop from the status bits (:data:`SCALED`). A half
    that never arrived is left out (its keys are absent).
    """
    values = struct.unpack(_FORMAT, packed)
    flags, index, t_ms = values[0], values[1], values[2]
    out = {"i": index}
    dropped = 0
    n_state = len(STATE_FIELDS)
    if flags & HAS_STATE:
        out["t"] = t_ms / 1000.0
        dropped += _put(out, STATE_FIELDS, values[3:3 + n_state])
    if flags & HAS_CONTROL:
        dropped += _put(out, CONTROL_FIELDS, values[3 + n_state:])
        status = out["status"]
        out["armed"] = bool(status & _ARMED)
        out["estop"] = bool(status & _ESTOP)
    return out, dropped


class Merger:
    """Pairs TelemetryState and TelemetryControl by sample index.

    ``add(msg)`` returns a list of packed samples that are ready: a pair as soon as both halves
    are in, or a lone half when a different index arrives (or :meth:`flush` is called), which
    is counted in ``partial``.
    """

    def __init__(self):
        self.index = None
        self.state = None
        self.control = None
        self.partial = 0
        self.duplicates = 0

    def add(self, msg):
        kind = msg["type"]
        if kind != "TelemetryState" and kind != "TelemetryControl":
            return []
        out = []
        if self.index is not None and msg["sample"] != self.index:
            out.extend(self.flush())
        self.index = msg["sample"]
        if kind == "TelemetryState":
            if self.state is not None:
                self.duplicates += 1
            self.state = msg
        else:
            if self.control is not None:
                self.duplicates += 1
            self.control = msg
        if self.state is not None and self.control is not None:
            out.append(pack(self.state, self.control))
            self._clear()
        return out

    def pending(self):
        return self.index is not None

    def flush(self):
        """The half-sample waiting for its other half, now (as partial), or nothing."""
        if self.index is None:
            return []
        packed = pack(self.state, self.control)
        self.partial += 1
        self._clear()
        return [packed]

    def _clear(self):
        self.index = None
        self.state = None
        self.control = None
