"""Fixtures of the telemetry tests: a local Realtime Database and a firebase-admin app bound to it."""

from __future__ import annotations

import itertools

import firebase_admin
import pytest

from sim.rtdb import start

_apps = itertools.count()


@pytest.fixture
def rtdb(tmp_path):
    """A fresh local database on a free loopback port, persisted under tmp_path, with fresh tokens;
    firebase-admin's emulator credential is accepted (the tools and the checks read with it)."""
    db = start(data=tmp_path / "rtdb.jsonl", robots=["clmr-01", "clmr-02"], allow_owner=True)
    yield db
    db.stop()


@pytest.fixture
def admin_app(rtdb):
    """A firebase-admin app whose databaseURL points at the local server (the SDK's emulator mode)."""
    app = firebase_admin.initialize_app(options={"databaseURL": rtdb.database_url("clmr")},
                                        name=f"clmr-test-{next(_apps)}")
    yield app
    firebase_admin.delete_app(app)
