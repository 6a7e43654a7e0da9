"""Test helpers: an MCAP file read back with the ``mcap`` reader, strict JSON, a JSON Schema check.

Shared by the run-log tests (tests/runtime/test_mcap_*.py) and the export tests
(tests/telemetry/test_export_*.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader


def strict_json(data: bytes) -> Any:
    """Decode a message; NaN and Infinity tokens (not JSON) fail."""
    def refuse(token: str) -> Any:
        raise ValueError(f"not JSON: {token}")
    return json.loads(data, parse_constant=refuse)


@dataclass
class Message:
    log_time: int
    publish_time: int
    value: Any


@dataclass
class McapFile:
    """What the reader finds: per topic its schema (name, encoding, JSON Schema), message
    encoding, messages in file order, the summary's counts; the metadata records."""

    schemas: dict[str, tuple[str, str, dict]] = field(default_factory=dict)
    encodings: dict[str, str] = field(default_factory=dict)
    messages: dict[str, list[Message]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def values(self, topic: str) -> list[Any]:
        return [m.value for m in self.messages.get(topic, [])]


def read_mcap(path: Path) -> McapFile:
    out = McapFile()
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{path}: no summary (not closed?)"
        for cid, ch in summary.channels.items():
            out.counts[ch.topic] = summary.statistics.channel_message_counts.get(cid, 0)
        for schema, channel, msg in reader.iter_messages(log_time_order=False):  # file order
            topic = channel.topic
            if topic not in out.schemas:
                out.schemas[topic] = (schema.name, schema.encoding, json.loads(schema.data))
                out.encodings[topic] = channel.message_encoding
            out.messages.setdefault(topic, []).append(Message(msg.log_time, msg.publish_time,
                                                              strict_json(msg.data)))
        out.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return out


_KINDS = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}


def _is(value: Any, kind: str) -> bool:
    if kind in ("number", "integer"):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        return ok and (kind == "number" or isinstance(value, int))
    return isinstance(value, _KINDS[kind])


def conforms(value: Any, schema: dict, where: str = "$") -> list[str]:
    """Where ``value`` breaks ``schema`` (the JSON Schema subset the log's schemas use: type,
    properties, items, oneOf of consts, minimum/maximum); [] when it conforms. A property the
    schema does not name is a problem too (a misspelt field)."""
    problems: list[str] = []
    kinds = schema.get("type")
    if kinds is not None:
        kinds = [kinds] if isinstance(kinds, str) else kinds
        if not any(_is(value, k) for k in kinds):
            return [f"{where}: {value!r} is not {'/'.join(kinds)}"]
    if "oneOf" in schema and value not in [c.get("const") for c in schema["oneOf"]]:
        problems.append(f"{where}: {value!r} is none of the constants")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if "minimum" in schema and value < schema["minimum"]:
            problems.append(f"{where}: {value} < {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            problems.append(f"{where}: {value} > {schema['maximum']}")
    if isinstance(value, dict) and "properties" in schema:
        props = schema["properties"]
        problems += [f"{where}.{k}: not in the schema" for k in value if k not in props]
        for k, v in value.items():
            if k in props:
                problems += conforms(v, props[k], f"{where}.{k}")
    if isinstance(value, list) and "items" in schema:
        for i, v in enumerate(value):
            problems += conforms(v, schema["items"], f"{where}[{i}]")
    return problems
