"""Processes the tests start (bringup, single nodes), their output collected line by line."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path


class OutputProcess:
    """A subprocess whose stdout and stderr lines are collected as they come."""

    def __init__(self, cmd: list[str], env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=dict(os.environ) if env is None else env,
                                     stdin=subprocess.DEVNULL)
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip('\n'))

    def wait_for(self, pattern: str, timeout: float = 20.0) -> bool:
        """True once a line matches ``pattern``; False at the timeout or when the process ends."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(re.search(pattern, ln) for ln in list(self.lines)):
                return True
            if self.proc.poll() is not None:
                self._t.join(2.0)
                return any(re.search(pattern, ln) for ln in self.lines)
            time.sleep(0.02)  # polling a condition with a timeout
        return False

    def finish(self, timeout: float = 30.0) -> int:
        """Exit code once the process ends by itself (killed after ``timeout``)."""
        try:
            code = self.proc.wait(timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self.join()
        return code

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        """Send ``sig`` and return the exit code (killed after ``timeout``)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.finish(timeout)

    def join(self) -> None:
        self._t.join(5.0)

    def pids(self) -> dict[str, int]:
        """Node name -> pid, from bringup's 'started NODE (pid N)' lines."""
        out = {}
        for line in list(self.lines):
            m = re.search(r'started (\S+) \(pid (\d+)\)', line)
            if m:
                out[m.group(1)] = int(m.group(2))
        return out

    def kill(self) -> None:
        """Kill the process and every node it reported starting."""
        if self.proc.poll() is None:
            self.proc.kill()
        for pid in self.pids().values():
            if alive(pid):
                os.kill(pid, signal.SIGKILL)

    @property
    def text(self) -> str:
        return '\n'.join(self.lines)


def bringup(*args: str) -> OutputProcess:
    """`prior-slam bringup ARGS` as a subprocess."""
    return OutputProcess([str(Path(sys.executable).with_name('prior-slam')), 'bringup', *args])


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return False
    return stat.rsplit(')', 1)[1].split()[0] != 'Z'
