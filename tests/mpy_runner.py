"""Run a script on a real MicroPython interpreter (the WebAssembly port from npm) under Node.

    from tests.mpy_runner import run_micropython
    out = run_micropython("import clmr_protocol\\nprint(clmr_protocol.PROTOCOL_VERSION)",
                          modules={"clmr_protocol": Path("esp32/clmr_protocol.py")})

``modules`` (name -> source text or a path) become importable; ``files`` (path -> bytes) are
written into the interpreter's in-memory file system. Returns the script's stdout. Raises
:class:`MicroPythonUnavailable` if node or the npm package (``npm ci`` in esp32/) is missing, and
:class:`MicroPythonError` (with the MicroPython traceback) if the script raises.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
from collections.abc import Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGE = REPO / "esp32" / "node_modules" / "@micropython" / "micropython-webassembly-pyscript"
ENTRY = PACKAGE / "micropython.mjs"

_DRIVER = r"""
import { readFileSync } from "fs";
import { pathToFileURL } from "url";
const job = JSON.parse(readFileSync(process.argv[2], "utf8"));
const { loadMicroPython } = await import(pathToFileURL(job.entry).href);
const out = [];
const err = [];
const mp = await loadMicroPython({
  heapsize: job.heapsize, linebuffer: false,
  stdout: (d) => out.push(Buffer.from(d)), stderr: (d) => err.push(Buffer.from(d)),
});
const mkdirs = (path) => {
  let cur = "";
  for (const part of path.split("/").slice(1, -1)) {
    cur += "/" + part;
    try { mp.FS.mkdir(cur); } catch (e) { /* exists */ }
  }
};
for (const [path, b64] of Object.entries(job.files)) {
  mkdirs(path);
  mp.FS.writeFile(path, Buffer.from(b64, "base64"));
}
let code = 0;
try {
  mp.runPython("import sys\nsys.path.insert(0, '/lib')\n");
  mp.runPython(job.script);
} catch (e) {
  err.push(Buffer.from(String(e.message || e)));
  code = 1;
}
process.stdout.write(Buffer.concat(out));
process.stderr.write(Buffer.concat(err));
process.exitCode = code;
"""


class MicroPythonUnavailable(RuntimeError):
    """node or the MicroPython npm package is not installed."""


class MicroPythonError(RuntimeError):
    """The script raised on MicroPython; the message holds its traceback."""


def _source(value: str | Path) -> bytes:
    return Path(value).read_bytes() if isinstance(value, Path) else value.encode("utf-8")


def run_micropython(script: str, modules: Mapping[str, str | Path] | None = None,
                    files: Mapping[str, bytes] | None = None, *, heapsize: int = 8 << 20,
                    timeout: float = 120.0) -> str:
    """Run ``script`` on MicroPython with ``modules`` importable; return its stdout (text)."""
    node = shutil.which("node")
    if node is None:
        raise MicroPythonUnavailable("node is not on PATH: install Node.js (apt-get install nodejs)")
    if not ENTRY.is_file():
        raise MicroPythonUnavailable(f"MicroPython npm package missing at {PACKAGE.relative_to(REPO)}: "
                                     "run `npm ci` in esp32/")
    blobs = {f"/lib/{name.replace('.', '/')}.py": _source(src) for name, src in (modules or {}).items()}
    blobs.update(files or {})
    job = {"entry": str(ENTRY), "heapsize": heapsize, "script": script,
           "files": {k: base64.b64encode(v).decode("ascii") for k, v in blobs.items()}}
    with tempfile.TemporaryDirectory(prefix="mpy-") as tmp:
        driver = os.path.join(tmp, "driver.mjs")
        job_path = os.path.join(tmp, "job.json")
        Path(driver).write_text(_DRIVER, encoding="utf-8")
        Path(job_path).write_text(json.dumps(job), encoding="utf-8")
        proc = subprocess.run([node, driver, job_path], capture_output=True, timeout=timeout)
    if proc.returncode != 0:
        raise MicroPythonError(proc.stderr.decode("utf-8", "replace").strip() or f"exit {proc.returncode}")
    return proc.stdout.decode("utf-8", "replace")
