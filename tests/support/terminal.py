"""A ``clmr`` command whose terminal is a pty: the test types keys on the master side and reads the
lines the command writes (its stdout or its stderr)."""

from __future__ import annotations

import os
import subprocess
import sys
import termios
import threading
import time

from tests.support.repo_paths import repo_env


class TerminalProcess:
    def __init__(self, *args: str, lines_from: str = "stdout", new_session: bool = False) -> None:
        self.master, self.slave = os.openpty()
        self.termios_before = termios.tcgetattr(self.slave)
        out = subprocess.PIPE if lines_from == "stdout" else subprocess.DEVNULL
        self.proc = subprocess.Popen([sys.executable, "-m", "jetson.cli", *args], stdin=self.slave,
                                     stdout=out, stderr=subprocess.PIPE, env=repo_env(), text=True,
                                     start_new_session=new_session)
        self.lines: list[str] = []
        stream = self.proc.stdout if lines_from == "stdout" else self.proc.stderr
        threading.Thread(target=lambda: self.lines.extend(stream), daemon=True).start()

    def type(self, keys: bytes, times: int = 1, every_s: float = 0.05) -> None:
        for _ in range(times):
            os.write(self.master, keys)
            time.sleep(every_s)  # the reader's poll period

    def said(self, text: str) -> bool:
        return any(text in line for line in self.lines)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        for fd in (self.master, self.slave):
            os.close(fd)
