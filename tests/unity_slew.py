"""The Unity session's slew program (clients/unity/Tests~/Slew/SlewRun.cs) as a process: built
with Mono's mcs against Runtime/, run against a live service, its JSON lines read on a queue.
Shared by tests/test_unity_sample.py (the invariants) and bench/bench_unity_slew.py (the
figures)."""

from __future__ import annotations

import json
import queue
import shutil
import subprocess
import threading
import time
from pathlib import Path

from tests.conftest import ROOT, mono_tools

UNITY = ROOT / "clients" / "unity"


def build(out: Path) -> Path:
    """slew.exe in ``out`` (with Json.NET beside it): Runtime/ and Tests~/Slew, warnings as
    errors."""
    mcs, json_dll = mono_tools()
    shutil.copy(json_dll, out / "Newtonsoft.Json.dll")
    exe = out / "slew.exe"
    sources = [str(p) for p in sorted((UNITY / "Runtime").glob("*.cs"))]
    sources.append(str(UNITY / "Tests~" / "Slew" / "SlewRun.cs"))
    r = subprocess.run(
        [
            mcs,
            "-nologo",
            "-warnaserror+",
            f"-out:{exe}",
            f"-r:{out / 'Newtonsoft.Json.dll'}",
            "-r:System.Net.Http.dll",
        ]
        + sources,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return exe


class SlewProcess:
    """``mono slew.exe URL [args]``: commands on stdin, JSON lines on a queue."""

    def __init__(self, exe: Path, url: str, *args: str):
        self.proc = subprocess.Popen(
            ["mono", str(exe), url, *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            cwd=exe.parent,
        )
        self.lines: queue.Queue[dict] = queue.Queue()
        self.seen: list[dict] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(json.loads(line))

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_until(self, what: str, predicate, timeout: float = 90.0) -> dict:
        """The first line from now on that ``predicate`` accepts (a generous limit)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            self.seen.append(line)
            if predicate(line):
                return line
        raise AssertionError(f"no {what} (waited up to {timeout} s); seen last: {self.seen[-8:]}")

    def enter(self, phase: str, timeout: float = 120.0) -> dict:
        """Start ``phase`` and wait until the harness counts in it (its first progress line
        there): what the test does next (a stop, a kill) then falls inside the phase, however
        slowly the harness reads its stdin on a loaded machine."""
        self.send(f"phase {phase}")
        return self.frames(0, phase, timeout)

    def frames(self, n: int, phase: str | None = None, timeout: float = 120.0) -> dict:
        """Wait until ``n`` more frames passed (in ``phase``, if given): a progress line."""
        start = None

        def enough(line: dict) -> bool:
            nonlocal start
            if line.get("event") != "progress" or (phase is not None and line["phase"] != phase):
                return False
            start = line["frames"] if start is None else start
            return line["frames"] - start >= n

        return self.wait_until(f"{n} frames", enough, timeout)

    def finish(self) -> dict:
        self.send("quit")
        summary = self.wait_until("the summary", lambda line: line.get("event") == "summary", 120)
        self.proc.wait(timeout=60)
        return summary

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
