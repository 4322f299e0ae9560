"""Benchmark of the AgentState wire format: microseconds per encode and per decode.

Run by hand; prints figures and asserts nothing:

    python bench/bench_messages.py            # 200 000 rounds
    python bench/bench_messages.py --rounds 20000

decode_state runs in the Zenoh callback for every neighbour message, so it sits on the reaction
latency path (neighbour publishes -> our setpoint leaves the socket). Also timed: json.loads
alone, the floor any JSON decoder pays, and a rejected message (wrong version) and a spoofed
one, which must not cost more than a good one.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from swarmlink.errors import PeerMessageError  # noqa: E402
from swarmlink.messages import AgentState, decode_state, encode_state  # noqa: E402


def time_us(fn: Callable[[], object], rounds: int) -> float:
    """Best of three runs of ``rounds`` calls, in microseconds per call."""
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(rounds):
            fn()
        best = min(best, time.perf_counter() - start)
    return best / rounds * 1e6


def rejected(payload: bytes, key_sender: str | None = None) -> Callable[[], object]:
    """A call that decodes ``payload`` and swallows the expected PeerMessageError."""

    def call() -> object:
        try:
            return decode_state(payload, key_sender=key_sender)
        except PeerMessageError as exc:
            return exc

    return call


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=200_000)
    args = parser.parse_args()

    state = AgentState(
        sender="uav-07",
        seq=123_456,
        stamp_s=1_765_600_000.125,
        phase="formation",
        pos_ned_m=(12.345678901, -3.21, -5.000001),
        vel_ned_m_s=(0.48123, -0.0271, 0.0),
        yaw_rad=1.5707963267948966,
        v_share=0.0314159,
        degraded=False,
    )
    payload = encode_state(state)
    wrong_version = payload.replace(b'"v":1', b'"v":2')
    text = payload.decode()

    print(f"python {platform.python_version()} on {platform.machine()}, {args.rounds} rounds")
    print(f"message: {len(payload)} bytes: {text}")
    rows = [
        ("encode_state", lambda: encode_state(state)),
        ("decode_state", lambda: decode_state(payload, key_sender="uav-07")),
        ("json.loads only (floor)", lambda: json.loads(text)),
        ("decode, wrong version", rejected(wrong_version)),
        ("decode, spoofed sender", rejected(payload, key_sender="uav-08")),
    ]
    for name, fn in rows:
        print(f"{name:28s} {time_us(fn, args.rounds):7.2f} us")


if __name__ == "__main__":
    main()
