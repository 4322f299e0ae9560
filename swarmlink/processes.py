"""Child processes of ``swarmlink run``: start each in its own session, record, stop by group.

Owns the life of the launcher's children and nothing else: it knows no mission, no Zenoh and
no MAVLink. Every child gets ``start_new_session=True`` (a Ctrl-C in the terminal reaches the
launcher only, and the child's whole process group can be signalled); its stderr goes to
``NAME.log`` and, when asked, its stdout to ``NAME.out`` in the run folder; every PID is
recorded in ``pids.json`` (``{"launcher": pid, "children": {name: pid}}``) the moment it starts,
so a test or an operator can check that nothing was left behind. ``stop`` is SIGINT once, a
bounded wait, then SIGKILL to the process group (zenoh ``tests/examples_check.py`` pattern).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

__all__ = ["ChildProcess", "ProcessRegistry", "log_tail"]


@dataclass
class ChildProcess:
    """One child of a run and where its output goes."""

    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path
    out_path: Path | None
    started_s: float
    """Launcher-relative start time [s]."""
    files: list[IO[bytes]] = field(default_factory=list)
    exit_code: int | None = None
    interrupted: bool = False
    """SIGINT was sent (once only: a second one may mean "abort" to the child)."""


class ProcessRegistry:
    """Every child of a run: start in its own session, record PIDs, stop by process group.

    Args:
        run_dir: where each child's ``NAME.log`` (stderr), ``NAME.out`` (stdout, if captured),
            ``NAME.cmd`` and the common ``pids.json`` go.
        t0_s: the run's start on ``time.monotonic()``; ``ChildProcess.started_s`` counts from it.
    """

    def __init__(self, run_dir: Path, t0_s: float) -> None:
        self.run_dir = run_dir
        self.t0_s = t0_s
        self.children: dict[str, ChildProcess] = {}

    def start(self, name: str, argv: Sequence[str], *, capture_stdout: bool,
              cwd: Path | None = None, env: Mapping[str, str] | None = None,
              nice: int = 0) -> ChildProcess:
        """Start ``argv`` as child ``name`` in a new session and record its PID.

        ``cwd`` and ``env`` are its working folder and whole environment (default: ours).
        ``nice`` > 0 runs it at that niceness (``nice -n``), and its session's scheduling group
        too where Linux has them (``/proc/PID/autogroup``): each new session is a group of its
        own, and groups share the CPU equally whatever their threads' niceness.

        Raises:
            OSError: the program cannot be started or the run folder is not writable.
        """
        log_path = self.run_dir / f"{name}.log"
        out_path = self.run_dir / f"{name}.out" if capture_stdout else None
        err = open(log_path, "wb")
        out = open(out_path, "wb") if out_path is not None else None
        try:
            if nice > 0:
                argv = ["nice", "-n", str(nice), *argv]
            (self.run_dir / f"{name}.cmd").write_text(" ".join(argv) + "\n")
            popen = subprocess.Popen(
                list(argv), stdin=subprocess.DEVNULL,
                stdout=out if out is not None else subprocess.DEVNULL, stderr=err,
                cwd=cwd, env=None if env is None else dict(env),
                start_new_session=True,  # Ctrl-C reaches the launcher only; we stop children
            )
        except BaseException:
            err.close()
            if out is not None:
                out.close()
            raise
        if nice > 0:
            _nice_session_group(popen.pid, nice)
        child = ChildProcess(name, popen, log_path, out_path, time.monotonic() - self.t0_s,
                       [f for f in (err, out) if f is not None])
        self.children[name] = child
        self._write_pids()
        return child

    def _write_pids(self) -> None:
        data = {"launcher": os.getpid(),
                "children": {name: c.popen.pid for name, c in self.children.items()}}
        tmp = self.run_dir / "pids.json.tmp"
        tmp.write_text(json.dumps(data, indent=1) + "\n")
        tmp.replace(self.run_dir / "pids.json")

    def poll(self, child: ChildProcess) -> int | None:
        """The child's exit code (negative: killed by that signal), or None while it runs."""
        if child.exit_code is None:
            code = child.popen.poll()
            if code is not None:
                child.exit_code = code
                for f in child.files:
                    f.close()
        return child.exit_code

    def signal(self, child: ChildProcess, signum: int) -> None:
        """Send ``signum`` to the child's process group (SIGINT at most once; none once exited)."""
        if self.poll(child) is not None:
            return
        if signum == signal.SIGINT:
            if child.interrupted:
                return
            child.interrupted = True
        try:
            os.killpg(child.popen.pid, signum)
        except ProcessLookupError:
            pass

    def wait(self, children: Sequence[ChildProcess], timeout_s: float) -> bool:
        """Wait until all of ``children`` exited or ``timeout_s`` passed; True if all did."""
        deadline = time.monotonic() + timeout_s
        while True:
            if all(self.poll(c) is not None for c in children):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)

    def stop(self, children: Sequence[ChildProcess], grace_s: float) -> None:
        """SIGINT, wait up to ``grace_s``, then SIGKILL the process groups and reap."""
        for c in children:
            self.signal(c, signal.SIGINT)
        if not self.wait(children, grace_s):
            for c in children:
                self.signal(c, signal.SIGKILL)
        for c in children:
            # The group may still hold grandchildren even when the leader is gone.
            try:
                os.killpg(c.popen.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            try:
                c.popen.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                pass
            self.poll(c)
            for f in c.files:
                f.close()


def log_tail(path: Path, lines: int = 6) -> str:
    """The last ``lines`` lines of a log, indented, for an error message ('' if unreadable)."""
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return "\n".join("    " + line for line in text[-lines:])


def _nice_session_group(pid: int, nice: int) -> None:
    """Give the scheduling group of ``pid``'s session (Linux autogroup, made by its setsid,
    which ``Popen`` has run by the time it returns) the niceness ``nice``. Without it a
    child's niceness counts only against its own threads. Nothing to do where the kernel has
    no autogroups; raising a niceness needs no privilege."""
    try:
        with open(f"/proc/{pid}/autogroup", "w") as group:
            group.write(f"{nice}\n")
    except OSError:
        pass  # no autogroups here (or the child is already gone): the plain niceness stands
