"""Zenoh's own log lines in Python ``logging``, and refused peers reported once per source.

This module owns the process's file descriptor 1 once ``install_zenoh_log_bridge`` has run, and
the words in which a refused TLS link is reported (issue 13: a refused peer is logged once per
source, rate-limited, never fatal). It must not open sessions, read the mission or decide who
gets a link (``zenoh_security.py`` does); it only reports what Zenoh says, in our words, with
what to do next.

How it works. zenoh-python has no logging callback: ``zenoh.init_log_from_env_or(filter)``
installs a Rust ``tracing`` subscriber that writes text lines to file descriptor 1. So the
bridge points fd 1 at a pipe, gives Python's ``sys.stdout`` a line-buffered stream on the real
stdout (a JSON line a command prints still reaches its reader at once and in order, whether
stdout is a terminal, a pipe or a file), and a daemon thread reads the pipe:

- a refused link (below) goes to ``RefusalLimiter``, which logs one WARNING per (source,
  reason) per window on ``swarmlink.transport.zenoh_log``, so the CLI's ``swarmlink`` level
  shows it, and counts the ones it holds back for the next report;
- any other Zenoh line goes to ``logging.getLogger("zenoh.<target>")`` at its own level (the CLI
  leaves libraries at WARNING); a few WARN lines an operator cannot act on are lowered
  (``_LOWERED``);
- a line that is not Zenoh's (something else that writes to fd 1: a C library, a child process
  that inherited it) is written to the real stdout unchanged.

At exit (``ZenohLogBridge.stop``, registered with ``atexit``) fd 1 is pointed at stderr, so the
pipe drains and later Zenoh lines can never land on stdout, and the counts still held are logged
at INFO.

Facts about eclipse-zenoh 1.10.2 this module relies on (measured on loopback with mutual TLS):

- ``init_log_from_env_or`` writes ``<time>Z <LEVEL> [<thread>] ThreadId(<n>) <target>: <text>``
  lines, one per event, to fd 1 at write time (so redirecting fd 1 before or after it works);
  the first call in a process wins and later ones are ignored; ``RUST_LOG`` in the environment
  replaces the filter; ``NO_COLOR=1`` must be set before the call to drop colour codes.
  ``zenoh.open`` never installs it by itself.
- A refused inbound TLS link (we listen) is one WARN on target ``zenoh_link_tls::unicast``
  whose text ends with ``". Hint: increase the system open file limit."`` and names no address:
  ``peer sent no certificates``; ``invalid peer certificate: UnknownIssuer`` (a certificate not
  signed by our CA; ``BadSignature`` when its CA has our CA's name);
  ``invalid peer certificate: certificate expired: ...``; ``received fatal alert: UnknownCA``
  (the other side refused *our* certificate: it trusts another CA; ``DecryptError`` when that CA
  has our CA's name); ``received corrupt message of type InvalidContentType`` (plain TCP).
  Zenoh then pauses accepting for 100 ms, so a flood costs at most ten lines a second.
- A refused outbound link (we dial) is on target ``zenoh::net::runtime::orchestrator``:
  ``Unable to connect to tls/HOST:PORT! <reason> at <file>:<line>.`` at WARN from a client,
  ``Unable to connect to configured peer tls/HOST:PORT! <reason> ... Retry in 1s.`` at DEBUG
  from a peer or router (every retry, 1 s, 2 s, then every 4 s), hence ``DEFAULT_FILTER``.
  Reasons: ``received fatal alert: CertificateRequired | UnknownCA | DecryptError |
  CertificateExpired`` (the listener refused us) and ``invalid peer certificate: ...`` (we
  refused the listener).
- ``zenoh_link_tls::utils`` warns ``Skipping name verification of TLS server`` on every dial
  (``verify_name_on_connect`` is off on purpose, ``zenoh_security.py``): filtered out.
- Access-control denials are logged only at TRACE, with texts that also appear for allowed
  messages; they are not reported here.

Limits:

- Inbound refusals are reported per reason, not per address: Zenoh 1.10 does not say who
  connected, so the line says so, and one noisy stranger and a misconfigured member with the
  same fault share one report.
- It relies on Zenoh 1.10's message texts. A text it does not recognise is still logged (a
  refused inbound link as "the TLS handshake failed", anything else on ``zenoh.<target>``), but
  a reworded outbound refusal would be logged by Zenoh's words at Zenoh's level only.
- A failed dial to a peer learned by gossip or scouting is, by Zenoh's source (not measured
  here), logged at TRACE per address and as one WARN without a reason; that WARN is forwarded,
  not reported as a refusal.
- Zenoh's log is the process's: ``RUST_LOG=off`` (or any filter without WARN for
  ``zenoh_link_tls`` and DEBUG for the orchestrator) silences the reports, and if something
  installed Zenoh's logger before the bridge, its filter and format stay (lines it cannot parse
  then pass through to stdout). A Zenoh message that spans several lines (none at WARN in 1.10,
  measured) would have its continuation lines passed through to stdout.
- fd 1 is shared: anything else writing to it goes through the pipe (unchanged, but a partial
  line waits for its newline and may interleave with Python's output at line boundaries); a
  child process started with the default stdout inherits the pipe (give it ``stdout=`` a file
  or ``sys.stdout``), and at exit a child still holding it delays the drain by at most
  ``STOP_TIMEOUT_S``. Code that kept a reference to the old ``sys.stdout`` writes through the
  pipe too.
- If the reader thread cannot keep up, Zenoh's logging thread waits on the pipe (its buffer is
  raised to 1 MiB where Linux allows); with the default filter Zenoh writes a few lines a second
  at most.
"""

from __future__ import annotations

import atexit
import logging
import os
import re
import sys
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Final, TextIO

import zenoh

from swarmlink.clock import Clock, MonotonicClock

__all__ = [
    "DEFAULT_FILTER",
    "MAX_SOURCES",
    "STOP_TIMEOUT_S",
    "Refusal",
    "RefusalLimiter",
    "ZenohLine",
    "ZenohLogBridge",
    "classify",
    "install_zenoh_log_bridge",
    "parse_line",
]

log = logging.getLogger(__name__)

DEFAULT_FILTER: Final = (
    "warn,"
    "zenoh_link_tls::utils=error,"  # "Skipping name verification of TLS server", every dial
    "zenoh::net::runtime::orchestrator=debug"  # a peer's or router's refused dials are DEBUG
)
"""The Rust log filter the bridge asks for (``RUST_LOG`` in the environment replaces it)."""

MAX_SOURCES: Final = 256
"""(source, reason) pairs the limiter remembers; the oldest is forgotten beyond that."""

STOP_TIMEOUT_S: Final = 1.0
"""How long ``stop`` waits for the pipe to drain at exit [s]."""

TRACE: Final = logging.DEBUG - 5
_LEVELS: Final = {"TRACE": TRACE, "DEBUG": logging.DEBUG, "INFO": logging.INFO,
                  "WARN": logging.WARNING, "ERROR": logging.ERROR}
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
# 2026-12-17T13:34:09.796615Z  WARN acc-0 ThreadId(05) span{a=1}:b: zenoh_link_tls::unicast: text
# The thread name, its id and the spans are optional. Parsed in steps, each linear in the
# line's length (one regex for all of it backtracked for minutes on a long span).
_HEAD = re.compile(r"\d{4}-\d\d-\d\dT\S+\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s+"
                   r"(?:(?:\S+\s+)?ThreadId\(\d+\)\s+)?")
_TARGET = re.compile(r"[A-Za-z_]\w*(?:::\w+)*: ")
_MAX_SPANS: Final = 8
_MAX_LINE: Final = 1 << 20  # bytes of one line the pump holds at once
_INBOUND_TARGET: Final = "zenoh_link_tls::unicast"
_HINT: Final = ". Hint: increase the system open file limit."
_DIAL_TARGET: Final = "zenoh::net::runtime::orchestrator"
_DIAL = re.compile(r"^Unable to connect to (?:configured peer )?(?P<endpoint>[a-z0-9]+/\S+?)! "
                   r"(?P<reason>.*?)(?:\.\s*Retry in \S+)?$")
_AT_SOURCE = re.compile(r"\s+at /\S+:\d+\.?")  # " at /root/.cargo/.../unicast.rs:226."
# "Can not create a new TLS link bound to IpAddress(V4(Ipv4Addr([127, 0, 0, 1]))): " (a dial)
_BOUND_TO = re.compile(r"^Can not create a new \w+ link bound to [^:]*: ")
_LOWERED: Final = (  # Zenoh WARNs with nothing to act on here, and the level they get instead
    # Also the text of the ZError a client's zenoh.open raises; the line before names the reason.
    (re.compile(r"^Unable to connect to any of \["), logging.DEBUG),
    # A peer started before the peers it connects to (agents start in any order).
    (re.compile(r"^Scouting delay elapsed before start conditions are met"), logging.INFO),
)
_VALIDATE: Final = "swarmlink validate MISSION"
_NEW_CREDENTIALS: Final = ("make new ones on the ground station ('swarmlink credentials MISSION "
                           "--out DIR --force') and copy them to every machine")


@dataclass(frozen=True)
class ZenohLine:
    """One line of Zenoh's log."""

    level: int
    """Its level as a ``logging`` level (TRACE is ``TRACE``, below DEBUG)."""
    target: str
    """The Rust module that logged it, e.g. ``zenoh_link_tls::unicast``."""
    message: str


@dataclass(frozen=True)
class Refusal:
    """A TLS link that did not come up, in our words."""

    source: str | None
    """The endpoint we dialled, or None for an inbound link (Zenoh does not say who)."""
    reason: str
    """A short key: ``no-certificate``, ``foreign-certificate``, ``rejected-us``, ... ."""
    words: str
    """What happened, for the operator."""
    advice: str
    """What to do next."""
    detail: str
    """Zenoh's own text, without source paths."""


@dataclass(frozen=True)
class _Reason:
    key: str
    needles: tuple[str, ...]
    words: str
    advice: str


# The peer's certificate is out of date, whichever side of the link we are on.
_EXPIRED: Final = _Reason(
    "expired", ("certificate expired",), "its certificate has expired",
    f"check that peer's credentials: {_VALIDATE} on its machine; {_NEW_CREDENTIALS}")
_NOT_YET_VALID: Final = _Reason(
    "not-yet-valid", ("not valid yet", "NotValidYet"), "its certificate is not valid yet",
    f"check both machines' clocks, then that peer's credentials: {_VALIDATE} on its machine")

# First match wins, so the specific texts come before the general ones ("invalid peer
# certificate: certificate expired" before "invalid peer certificate").
_INBOUND: Final = (
    _Reason("no-certificate", ("peer sent no certificates",), "it presented no certificate",
            "if it is one of this swarm's, start it with the swarm's credentials "
            f"(--credentials DIR) and check them: {_VALIDATE} on its machine"),
    _EXPIRED,
    _NOT_YET_VALID,
    _Reason("foreign-certificate", ("invalid peer certificate",),
            "its certificate is not signed by this swarm's CA (another swarm's, or made by "
            "another 'swarmlink credentials' run)",
            "if it is one of this swarm's, give it this swarm's credentials and check them: "
            f"{_VALIDATE} on its machine"),
    _Reason("we-expired", ("CertificateExpired",),
            "it refused this session's certificate as expired",
            f"check this machine's clock and credentials: {_VALIDATE} here"),
    _Reason("rejected-us", ("received fatal alert",),
            "it refused this session's certificate: it trusts another CA (another swarm's "
            "member, or credentials other than this swarm's)",
            f"check that peer's credentials: {_VALIDATE} on its machine (its ca.pem must be "
            "this swarm's)"),
    _Reason("not-tls", ("InvalidContentType", "corrupt message"),
            "it does not speak TLS (a plain tcp/ endpoint, or not Zenoh at all)",
            "a member connects with tls/HOST:PORT and the swarm's credentials: check its "
            "--zenoh-connect"),
    _Reason("open-files", ("Too many open files", "os error 24"),
            "this process ran out of file descriptors",
            "raise the open file limit (ulimit -n) or run fewer sessions on this machine"),
)
_OUTBOUND: Final = (
    _Reason("no-certificate", ("CertificateRequired",),
            "it asks for a certificate and this session presented none",
            "start this process with the swarm's credentials (--credentials DIR) and check "
            f"them: {_VALIDATE}"),
    _Reason("we-expired", ("CertificateExpired",),
            "it refused this session's certificate as expired",
            f"check this machine's clock and credentials: {_VALIDATE}; if they have expired, "
            f"{_NEW_CREDENTIALS}"),
    _EXPIRED,
    _NOT_YET_VALID,
    _Reason("foreign-certificate", ("invalid peer certificate",),
            "its certificate is not signed by this swarm's CA",
            "check that the endpoint is one of this swarm's, then that peer's credentials: "
            f"{_VALIDATE} on its machine"),
    _Reason("rejected-us", ("received fatal alert",),
            "it refused this session's certificate: it trusts another CA",
            f"check that peer's credentials: {_VALIDATE} on its machine (its ca.pem must be "
            "this swarm's), and that the endpoint is one of this swarm's"),
    _Reason("not-tls", ("InvalidContentType", "corrupt message"),
            "it does not speak TLS",
            "check the endpoint: it must be a swarm member's tls/ listener"),
)


def parse_line(text: str) -> ZenohLine | None:
    """A line of Zenoh's log (colour codes allowed), or None if ``text`` is not one."""
    text = _ANSI.sub("", text) if "\x1b" in text else text
    head = _HEAD.match(text)
    if head is None:
        return None
    at = head.end()
    for _ in range(_MAX_SPANS + 1):  # the target, else skip a span ("name{fields}:...: ")
        target = _TARGET.match(text, at)
        if target is not None:
            return ZenohLine(_LEVELS[head[1]], text[at:target.end() - 2],
                             text[target.end():])
        at = text.find(": ", at)
        if at < 0:
            return None
        at += 2
    return None


def _clean(text: str) -> str:
    return _BOUND_TO.sub("", _AT_SOURCE.sub("", text).strip()).rstrip(".")[:300]


def _find(table: tuple[_Reason, ...], detail: str) -> _Reason | None:
    for reason in table:
        if any(needle in detail for needle in reason.needles):
            return reason
    return None


def classify(line: ZenohLine) -> Refusal | None:
    """The refused TLS link ``line`` reports, or None if it reports none (module docstring)."""
    if line.target == _INBOUND_TARGET and line.message.endswith(_HINT):
        detail = _clean(line.message[: -len(_HINT)])
        found = _find(_INBOUND, detail)
        if found is None:  # still a refused link, in words we do not know: keep Zenoh's
            key = "other: " + re.sub(r"\d+", "#", detail)[:120]  # one key for "after N s" etc.
            return Refusal(None, key, f"the TLS handshake failed ({detail})",
                           f"check that peer's credentials: {_VALIDATE} on its machine", detail)
        return Refusal(None, found.key, found.words, found.advice, detail)
    if line.target == _DIAL_TARGET:
        dial = _DIAL.match(line.message)
        if dial is not None:
            detail = _clean(dial["reason"])
            found = _find(_OUTBOUND, detail)
            if found is not None:  # else not a refusal (nobody listening, a timeout): forwarded
                return Refusal(dial["endpoint"], found.key, found.words, found.advice, detail)
    return None


class RefusalLimiter:
    """Logs a refusal at most once per (source, reason) per window, with the count held back.

    The first refusal of a pair is logged at once; those within ``window_s`` of the last report
    are counted, and the next one after the window is logged with that count. ``report_held``
    logs the counts still held (at exit). Memory is bounded: beyond ``max_sources`` pairs the
    one reported longest ago is forgotten (its held count with it; its next refusal is reported
    afresh). Thread-safe.
    """

    def __init__(self, logger: logging.Logger, window_s: float, *, clock: Clock | None = None,
                 max_sources: int = MAX_SOURCES) -> None:
        if not window_s >= 0.0:
            raise ValueError(f"window_s must be >= 0; got {window_s!r}")
        self.logger = logger
        self.window_s = float(window_s)
        self._clock = clock or MonotonicClock()
        self._max = max(1, int(max_sources))
        self._lock = threading.Lock()
        self._seen: OrderedDict[tuple[str | None, str], _Seen] = OrderedDict()

    def report(self, refusal: Refusal) -> bool:
        """Count ``refusal``, and log it unless its pair was reported within the window.

        Returns:
            True if it was logged.
        """
        now = self._clock.monotonic_s()
        key = (refusal.source, refusal.reason)
        with self._lock:
            seen = self._seen.get(key)
            if seen is not None and now - seen.reported_s < self.window_s:
                seen.held += 1
                seen.newest = refusal
                return False
            held = seen.held if seen is not None else 0
            since_s = now - seen.reported_s if seen is not None else 0.0
            self._seen[key] = _Seen(now, 0, refusal)
            self._seen.move_to_end(key)
            while len(self._seen) > self._max:
                self._seen.popitem(last=False)
        more = (f"; {held} more like this since the last report {since_s:.0f} s ago"
                if held else "")
        self.logger.warning("%s: %s; %s (zenoh: %s%s)", _subject(refusal.source), refusal.words,
                            refusal.advice, refusal.detail, more)
        return True

    def report_held(self) -> int:
        """Log (at INFO) the refusals counted but not yet reported, and forget the counts.

        Returns:
            How many pairs had some.
        """
        with self._lock:
            held = [(seen.held, seen.newest) for seen in self._seen.values() if seen.held]
            for seen in self._seen.values():
                seen.held = 0
        for count, refusal in held:
            self.logger.info("%s: %d more like this since the last report, until exit: %s "
                             "(zenoh: %s)", _subject(refusal.source), count, refusal.words,
                             refusal.detail)
        return len(held)


@dataclass(slots=True)
class _Seen:
    reported_s: float
    """Monotonic time of the pair's last report [s]."""
    held: int
    """Refusals counted since then."""
    newest: Refusal


def _subject(source: str | None) -> str:
    if source is None:
        return "refused a link from a peer (Zenoh does not say which address)"
    return f"no link with {source}"


class ZenohLogBridge:
    """Owns fd 1 and the thread that reads Zenoh's lines from it (``install_zenoh_log_bridge``).

    Attributes:
        limiter: where refusals are counted and logged.
        stdout: Python's stream on the real stdout (``sys.stdout`` after install, when it was
            the stream on fd 1).
    """

    def __init__(self, read_fd: int, stdout: TextIO, limiter: RefusalLimiter) -> None:
        self.limiter = limiter
        self.stdout = stdout
        self._read_fd = read_fd
        self._loggers: dict[str, logging.Logger] = {}
        self._stop_lock = threading.Lock()
        self._stopped = False
        self._thread = threading.Thread(target=self._pump, name="zenoh-log", daemon=True)

    @property
    def window_s(self) -> float:
        return self.limiter.window_s

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """Point fd 1 at stderr, let the pipe drain, and log the refusals still held.

        Idempotent; registered with ``atexit`` by ``install_zenoh_log_bridge``. Zenoh lines
        written after it go to stderr as Zenoh writes them, never to stdout.
        """
        with self._stop_lock:
            if self._stopped:
                return
            self._stopped = True
        try:
            self.stdout.flush()
        except (OSError, ValueError):
            pass
        try:
            os.dup2(2, 1)  # the pipe's last writer goes: the reader sees its end
        except OSError:
            try:
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 1)
                os.close(devnull)
            except OSError:
                pass
        self._thread.join(timeout_s)
        self.limiter.report_held()

    def _pump(self) -> None:
        # Never raises, and never stops reading before the pipe ends: a reader that gave up
        # would leave Zenoh's threads blocked on a full pipe.
        try:
            pipe = os.fdopen(self._read_fd, "rb")
        except OSError:
            return
        tail: bool | None = None  # within an over-long line: pass it on (True) or drop (False)
        with pipe:
            while True:
                try:
                    raw = pipe.readline(_MAX_LINE)
                except (OSError, ValueError):
                    return
                if not raw:
                    return
                if tail is None:
                    try:
                        zenohs = self._handle(raw)
                    except Exception:  # noqa: BLE001 - a bug here must not lose the line
                        zenohs = False
                        self._pass_through(raw)
                    if not raw.endswith(b"\n"):  # longer than _MAX_LINE: what of the rest?
                        tail = not zenohs  # Zenoh's is dropped (its start was logged)
                else:
                    if tail:
                        self._pass_through(raw)
                    if raw.endswith(b"\n"):
                        tail = None

    def _handle(self, raw: bytes) -> bool:
        """Log or pass on one line; True if it was Zenoh's."""
        line = parse_line(raw.decode("utf-8", "replace").rstrip("\r\n"))
        if line is None:
            self._pass_through(raw)
            return False
        refusal = classify(line)
        if refusal is not None:
            self.limiter.report(refusal)
            return True
        level = line.level
        for pattern, lowered in _LOWERED:
            if pattern.match(line.message):
                level = min(level, lowered)
                break
        logger = self._loggers.get(line.target)
        if logger is None:
            logger = logging.getLogger(_logger_name(line.target))
            if len(self._loggers) < 512:  # Rust modules are a finite set; stay bounded anyway
                self._loggers[line.target] = logger
        if logger.isEnabledFor(level):
            logger.log(level, "%s", line.message)
        return True

    def _pass_through(self, raw: bytes) -> None:
        try:
            self.stdout.flush()  # after what Python already wrote, not in the middle of it
            buffer = self.stdout.buffer
            buffer.write(raw)
            buffer.flush()
        except Exception:  # noqa: BLE001 - a closed or broken stdout must not stop the pump
            pass


def _logger_name(target: str) -> str:
    """``zenoh::net::runtime`` -> ``zenoh.net.runtime``; other crates go under ``zenoh.``."""
    dotted = target.replace("::", ".")
    return dotted if dotted == "zenoh" or dotted.startswith("zenoh.") else f"zenoh.{dotted}"


_install_lock = threading.Lock()
_bridge: ZenohLogBridge | None = None


def install_zenoh_log_bridge(*, window_s: float = 60.0) -> ZenohLogBridge | None:
    """Route Zenoh's log into Python ``logging`` and report refused links (module docstring).

    Call it once, early, before the first ``zenoh.open``; later calls return the first bridge
    (fd 1 and Zenoh's logger are the process's, not a session's). Never raises for fd trouble.

    Args:
        window_s: a (source, reason) pair is logged at most once per this many seconds.

    Returns:
        The bridge, or None if fd 1 cannot be redirected (closed, say): Zenoh then logs nothing,
        and why is logged at DEBUG.
    """
    global _bridge
    with _install_lock:
        if _bridge is not None:
            return _bridge
        limiter = RefusalLimiter(logging.getLogger(__name__), window_s)
        try:
            bridge = _take_fd1(limiter)
        except OSError as exc:
            log.debug("Zenoh's log is not bridged: cannot redirect file descriptor 1 (%s); "
                      "refused links are not reported", exc)
            return None
        _bridge = bridge
        atexit.register(bridge.stop)
        if logging.getLevelName(TRACE) == f"Level {TRACE}":  # RUST_LOG=trace: say so
            logging.addLevelName(TRACE, "TRACE")
        _init_zenoh_log()
        return bridge


def _take_fd1(limiter: RefusalLimiter) -> ZenohLogBridge:
    old = sys.stdout
    try:
        on_fd1 = old is not None and old.fileno() == 1
    except (AttributeError, OSError, ValueError):
        on_fd1 = False
    if old is not None:
        try:
            old.flush()  # what Python wrote so far goes out before the switch
        except (OSError, ValueError):
            pass
    real = os.dup(1)  # raises if fd 1 is closed, before anything has changed
    try:
        read_fd, write_fd = os.pipe()
    except OSError:
        os.close(real)
        raise
    try:
        try:
            import fcntl
            fcntl.fcntl(write_fd, fcntl.F_SETPIPE_SZ, 1 << 20)  # room for a burst (Linux)
        except (ImportError, AttributeError, OSError):
            pass
        os.dup2(write_fd, 1)
    except OSError:
        for fd in (read_fd, write_fd, real):
            os.close(fd)
        raise
    os.close(write_fd)
    stdout = os.fdopen(real, "w", buffering=1,
                       encoding=getattr(old, "encoding", None) or "utf-8",
                       errors=getattr(old, "errors", None) or "strict")
    if on_fd1:
        sys.stdout = stdout
    bridge = ZenohLogBridge(read_fd, stdout, limiter)
    bridge.start()
    return bridge


def _init_zenoh_log() -> None:
    # tracing-subscriber reads NO_COLOR when the subscriber is built; put it back afterwards so
    # the rest of the process (and its children) keep their colours.
    previous = os.environ.get("NO_COLOR")
    os.environ["NO_COLOR"] = "1"
    try:
        zenoh.init_log_from_env_or(DEFAULT_FILTER)
    except Exception as exc:  # noqa: BLE001 - no Zenoh log is better than no session
        log.debug("zenoh.init_log_from_env_or failed (%s): Zenoh logs nothing", exc)
    finally:
        if previous is None:
            os.environ.pop("NO_COLOR", None)
        else:
            os.environ["NO_COLOR"] = previous
