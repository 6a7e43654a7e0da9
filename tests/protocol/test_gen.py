"""The generator: outputs are fresh, and --check catches a stale or hand-edited output."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest
from protocol_testlib import REPO

import protocol
from protocol import gen

pytestmark = pytest.mark.timeout(60)


def test_generated_files_are_fresh():
    proc = subprocess.run([sys.executable, "-m", "protocol.gen", "--check"], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_check_names_each_stale_file(tmp_path):
    for rel in gen.targets():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(REPO / rel, tmp_path / rel)
    assert gen.run(check=True, repo=tmp_path) == []
    header = tmp_path / gen.CPP_HEADER
    v = protocol.PROTOCOL_VERSION
    header.write_text(header.read_text().replace(f"PROTOCOL_VERSION = {v}", f"PROTOCOL_VERSION = {v + 1}"))
    (tmp_path / gen.MPY_MODULE).unlink()
    assert sorted(gen.run(check=True, repo=tmp_path)) == sorted([gen.CPP_HEADER, gen.MPY_MODULE])
    assert sorted(gen.run(check=False, repo=tmp_path)) == sorted([gen.CPP_HEADER, gen.MPY_MODULE])
    assert gen.run(check=True, repo=tmp_path) == []
    assert header.read_text() == (REPO / gen.CPP_HEADER).read_text()


def test_doc_markers_are_required(tmp_path):
    doc = tmp_path / gen.DOC
    doc.parent.mkdir(parents=True)
    doc.write_text("# no markers\n")
    with pytest.raises(SystemExit, match="markers"):
        gen.gen_doc.splice(doc.read_text())
