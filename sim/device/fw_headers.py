"""The Mega firmware's constants, read from its headers (their one definition), for its Python twin.

:func:`firmware_constants` is the one reader: ``constexpr T kName = EXPR`` (several per declaration
too), ``static const T NAME = EXPR`` (the generated protocol header) and C enum entries
``CLMR_NAME = EXPR`` (pins.h). EXPR may be an integer or character literal, a cast, a name defined
before it in the same headers (namespaces dropped) and ``+ - * / % << >> | & ~``. A name that is
looked up and not found raises :class:`FirmwareHeaderError` naming it: a renamed constant fails
loudly at import, never silently. The derived values below are what the SIL device, the firmware
harness and the tests use.
"""

from __future__ import annotations

import ast
import operator
import re
from collections.abc import Callable
from pathlib import Path

# The checkout's headers; an installed wheel carries a verbatim copy beside this module (setup.py).
_PACKAGED_SRC = Path(__file__).resolve().parent / "firmware_src"
FIRMWARE_SRC = (_PACKAGED_SRC if _PACKAGED_SRC.is_dir()
                else Path(__file__).resolve().parents[2] / "arduino" / "clmr_firmware" / "src")

_COMMENT = re.compile(r"//[^\n]*|/\*.*?\*/", re.S)
_CONSTEXPR = re.compile(r"\bconstexpr\s+[\w:]+\s+(\w+\s*=[^;]+);")
_STATIC_CONST = re.compile(r"\bstatic\s+const\s+[\w:]+\s+(\w+\s*=[^;]+);")
_ENUM = re.compile(r"\benum\s+\w*\s*(?::\s*\w+\s*)?\{([^}]*)\}")
_CAST = re.compile(r"\(\s*(?:const\s+)?(?:u?int\d+_t|unsigned|int|long|char)\s*\)")
_SUFFIX = re.compile(r"\b(0[xX][0-9a-fA-F]+|\d+)[uUlL]+\b")


def _c_div(a: int, b: int) -> int:
    """C's integer division: truncates toward zero."""
    q = abs(a) // abs(b)
    return q if (a < 0) == (b < 0) else -q


_OPS: dict[type, Callable[..., int]]  # an operator's node type -> the operator on ints, as C does it
_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.FloorDiv: _c_div,
        ast.Mod: lambda a, b: a - _c_div(a, b) * b, ast.LShift: operator.lshift, ast.RShift: operator.rshift,
        ast.BitOr: operator.or_, ast.BitAnd: operator.and_, ast.USub: operator.neg, ast.UAdd: operator.pos,
        ast.Invert: operator.invert}


class FirmwareHeaderError(KeyError):
    """A constant the Python side needs is not (or no longer) defined in the firmware's headers."""


class FirmwareConstants(dict[str, int]):
    """``{name: value}`` of some headers; a missing or ambiguous name raises FirmwareHeaderError."""

    def __init__(self, values: dict[str, int], headers: tuple[str, ...], ambiguous: frozenset[str]):
        super().__init__(values)
        self.headers, self.ambiguous = headers, ambiguous

    def __missing__(self, name: str) -> int:
        where = f"{', '.join(self.headers)} ({FIRMWARE_SRC})"
        if name in self.ambiguous:
            raise FirmwareHeaderError(f"{name} has different values in different scopes of {where}")
        raise FirmwareHeaderError(f"{name} is not defined in {where}: renamed in the firmware? "
                                  "Update its Python twin.")


def _eval(node: ast.AST, names: dict[str, int]) -> int:
    if isinstance(node, ast.Expression):
        return _eval(node.body, names)
    if isinstance(node, ast.Constant) and isinstance(node.value, int):
        return node.value
    if isinstance(node, ast.Name):
        return names[node.id]  # KeyError: not (yet) known, the caller skips the constant
    if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
        return _OPS[type(node.op)](_eval(node.left, names), _eval(node.right, names))
    if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
        return _OPS[type(node.op)](_eval(node.operand, names))
    raise ValueError(f"not an integer constant expression: {ast.dump(node)}")


def evaluate(expr: str, names: dict[str, int]) -> int | None:
    """The value of a C integer constant expression, or None if it names an unknown constant or is
    not one (a macro from the build, a function call)."""
    text = re.sub(r"'(\\?.)'", lambda m: str(ord(m.group(1)[-1])), expr)
    text = _SUFFIX.sub(r"\1", _CAST.sub("", text))
    text = re.sub(r"\b(?:\w+::)+(\w+)", r"\1", text).replace("/", "//")
    try:
        return _eval(ast.parse(text.strip(), mode="eval"), names)
    except (KeyError, ValueError, SyntaxError, ZeroDivisionError):
        return None


def _definitions(text: str) -> list[str]:
    """``NAME = EXPR`` strings in the order the text defines them."""
    found: list[tuple[int, str]] = []
    for pattern in (_CONSTEXPR, _STATIC_CONST):
        for m in pattern.finditer(text):
            found += [(m.start(), d) for d in _split_commas(m.group(1))]
    for m in _ENUM.finditer(text):
        found += [(m.start(), d) for d in _split_commas(m.group(1)) if "=" in d]
    return [d for _, d in sorted(found, key=lambda x: x[0])]


def _split_commas(text: str) -> list[str]:
    """Split at the commas outside parentheses."""
    parts, depth, start = [], 0, 0
    for i, c in enumerate(text):
        depth += (c == "(") - (c == ")")
        if c == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return [p.strip() for p in [*parts, text[start:]] if p.strip()]


def firmware_constants(*headers: str, root: Path = FIRMWARE_SRC) -> FirmwareConstants:
    """The integer constants of these headers (paths under ``root``, the firmware's sources), in
    order. A name given different values (two namespaces) is ambiguous: looking it up raises."""
    out: dict[str, int] = {}
    ambiguous: set[str] = set()
    for h in headers:
        for decl in _definitions(_COMMENT.sub(" ", (root / h).read_text(encoding="utf-8"))):
            name, expr = (s.strip() for s in decl.split("=", 1))
            value = evaluate(expr, out)
            if value is None or name in ambiguous:
                continue
            if out.get(name, value) != value:
                ambiguous.add(name)
                del out[name]
                continue
            out[name] = value
    return FirmwareConstants(out, headers, frozenset(ambiguous))


_FW = firmware_constants("protocol/clmr_protocol.h", "fw_config.h", "duty.h", "hal.h", "uart.h", "pins.h",
                         "imu.h")
F_CPU_HZ = _FW["kCpuHz"]
HOST_BAUD = _FW["kHostBaud"]  # USART0 to the host (a pty ignores it)
RELAY_BAUD = _FW["kRelayBaud"]  # USART1 to the ESP32
MCU_TX_RING_BYTES = _FW["kRingBytes"] - 1  # the USART transmit rings (uart.h), one slot stays free
FW_VERSION = (_FW["kVersionMajor"], _FW["kVersionMinor"], _FW["kVersionPatch"])
# The firmware's limits for a Config (outside: clamped), from fw_config.h.
WATCHDOG_MS = (_FW["kWatchdogMsMin"], _FW["kWatchdogMsMax"])
FEEDBACK_PERIOD_US = (_FW["kFeedbackUsMin"], _FW["kFeedbackUsMax"])
PWM_HZ = (_FW["kPwmHzMin"], _FW["kPwmHzMax"])
# Battery (fw_config.h): below ABSENT the sense is not wired; LOW_BATTERY and UNDERVOLTAGE thresholds.
BATTERY_ABSENT_MV = _FW["kBatteryAbsentMv"]
LOW_BATTERY_MV = _FW["kLowBatteryMv"]
UNDERVOLTAGE_MV = _FW["kUndervoltageMv"]
BATTERY_FILTER_SAMPLES = 1 << _FW["kBatteryFilterShift"]  # first-order filter of weight 1 / this
# ADC (pins.h): 10 bits of the 5 V reference; the battery reaches it through the divider.
ADC_REF_MV = _FW["CLMR_ADC_REF_MV"]
ADC_COUNTS = _FW["CLMR_ADC_COUNTS"]
BATTERY_ADC_STEP_MV = ADC_REF_MV * _FW["CLMR_BATTERY_DIVIDER_X10"] / (ADC_COUNTS * 10)
FIRMWARE_DUTY_FULL = _FW["kDutyFull"]  # duty.h: the protocol's DUTY_FULL_SCALE (a test checks it)
# E-stop reset (fw_config.h): the input closed this long before a reset request clears the latch;
# the reset button's debounce; whether the board has the button (pins.h)
RESET_CLOSED_MS = _FW["kResetClosedMs"]
RESET_BUTTON_DEBOUNCE_MS = _FW["kResetButtonDebounceMs"]
RESET_BUTTON_FITTED = bool(_FW["CLMR_HAS_RESET_BUTTON"])
MCU_RX_RING_BYTES = _FW["kRingBytes"] - 1  # the USART0 receive ring (uart.h), one slot stays free
IMU_SAMPLE_PERIOD_US = _FW["kImuSamplePeriodUs"]  # the firmware reads the IMU on this grid (imu.h)


def pin_map() -> dict[str, int]:
    """The firmware's pin map (pins.h): ``CLMR_X = value`` -> ``{"X": value}``."""
    pins = firmware_constants("pins.h")
    return {k.removeprefix("CLMR_"): v for k, v in pins.items() if k.startswith("CLMR_")}
