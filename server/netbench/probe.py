"""Record one arm's states on its own machine (namespace), next to its agent.

Multi-host tests run this inside an agent's namespace, connected to the agent
over that namespace's loopback, so the arm's own view (holding, hold_reason,
latency) is seen even while the arm's network link is impaired or cut. It
writes one JSON line per state to ``--out`` and stops after ``--max-seconds``
or when its stdin closes.

Line: [stamp_ns, seq, holding, hold_reason, command_seq, latency_ns, q_rad[0], goal_current_a[0]]
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import IO

from agents import messages as wire
from agents.zenoh_session import ZenohConfig, open_session


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", required=True)
    p.add_argument("--key", required=True, help="e.g. igbt/xm430_pair/follower/state")
    p.add_argument("--out", required=True)
    p.add_argument("--max-seconds", type=float, default=300.0)
    a = p.parse_args(argv)
    with open(a.out, "w", buffering=1 << 16) as out:
        return _probe(a, out)


def _probe(a: argparse.Namespace, out: IO[str]) -> int:
    stop = threading.Event()
    dec = wire.WireDecoder(wire.ArmState)
    lock = threading.Lock()

    def on_state(sample) -> None:
        m = dec.try_decode(sample.payload.to_bytes())
        if m is None:
            return
        row = [
            m.stamp_ns,
            m.seq,
            m.holding,
            m.hold_reason,
            m.command_seq,
            m.latency_ns,
            m.q_rad[0],
            m.goal_current_a[0],
        ]
        with lock:
            out.write(json.dumps(row) + "\n")

    session = open_session(ZenohConfig(mode="client", connect=(a.connect,)))
    sub = session.declare_subscriber(a.key, on_state)

    def stop_at_eof() -> None:  # the parent closes our stdin to stop us
        sys.stdin.read()
        stop.set()

    threading.Thread(target=stop_at_eof, daemon=True).start()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print("netns_probe ready", flush=True)
    try:
        while not stop.wait(0.1):
            with lock:
                out.flush()
            a.max_seconds -= 0.1
            if a.max_seconds <= 0:
                break
    finally:
        sub.undeclare()
        session.close()
        with lock:  # not while a late on_state writes to it (the with in main closes it again: a no-op)
            out.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
