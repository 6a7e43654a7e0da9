"""Test helper: the messages of an MCAP file read back (:mod:`mcap_reading`) checked with ``jsonschema``
against Foxglove's JSON Schemas as pinned in jetson/runtime/logs/foxglove/schemas/ (read from the
files, not from log_schemas), the clmr.* ones against the schema the file stores.

Shared by tests/runtime/test_mcap_foxglove.py, test_mcap_run.py and tests/telemetry/test_export_formats.py.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import jsonschema

from jetson.runtime.logs.log_schemas import FOXGLOVE_SCHEMAS

if TYPE_CHECKING:  # imported as mcap_reading (tests/runtime) or tests.runtime.mcap_reading alike
    from mcap_reading import McapFile

PINNED = ("PoseInFrame", "FrameTransform", "SceneUpdate", "Log")


def pinned() -> dict[str, dict]:
    """Foxglove's schemas as pinned, by schema name."""
    out = {}
    for name in PINNED:
        schema = json.loads((FOXGLOVE_SCHEMAS / f"{name}.json").read_text(encoding="utf-8"))
        out[schema["title"]] = schema
    return out


def invalid(log: McapFile) -> dict[str, list[str]]:
    """Per topic, its messages that fail their schema (one line each): Foxglove's for a foxglove.*
    one (which the file must store unchanged), the stored one for a clmr.* one. {}: all valid."""
    schemas = pinned()
    bad: dict[str, list[str]] = {}
    for topic, (name, encoding, stored) in log.schemas.items():
        assert encoding == "jsonschema", topic
        schema = stored
        if name.startswith("foxglove."):
            schema = schemas[name]
            assert stored == schema, f"{topic}: the file's {name} is not Foxglove's as pinned"
        validator = jsonschema.Draft202012Validator(schema)
        for k, m in enumerate(log.messages[topic]):
            for error in validator.iter_errors(m.value):
                where = "/".join(map(str, error.absolute_path))
                bad.setdefault(topic, []).append(f"message {k}: {where}: {error.message}")
    return bad


def foxglove_topics(log: McapFile) -> set[str]:
    return {t for t, (name, _, _) in log.schemas.items() if name.startswith("foxglove.")}
