"""Publish or count samples and requests over a real Zenoh session, for the sample-link tests.

``pub`` publishes one sample (agents/delivery.py's sample publisher) and one request (its
request publisher) every ``--period-ms``, each carrying its sequence number. ``sub`` prints, every
``--window-ms``, one JSON line ``{"t": seconds since start, "sample": n, "request": n,
"request_max": highest request number so far}`` and stops after ``--seconds``.
"""

from __future__ import annotations

import argparse
import json
import threading
import time

from agents import delivery
from agents.zenoh_session import ZenohConfig, open_session


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("role", choices=["pub", "sub"])
    p.add_argument("--connect", required=True)
    p.add_argument("--sample-link", default="auto", choices=["auto", "udp", "off"])
    p.add_argument("--period-ms", type=float, default=5.0)
    p.add_argument("--window-ms", type=float, default=100.0)
    p.add_argument("--seconds", type=float, default=10.0)
    a = p.parse_args(argv)
    session = open_session(ZenohConfig(mode="client", connect=(a.connect,), sample_link=a.sample_link))
    try:
        return _pub(session, a) if a.role == "pub" else _sub(session, a)
    finally:
        session.close()


def _pub(session, a: argparse.Namespace) -> int:
    # Two threads, as in the product (an agent's loop publishes states; requests come from a UI
    # thread): a request blocked behind a stalled TCP link must not hold samples back.
    sample = delivery.sample_publisher(session, "probe/sample")
    request = delivery.request_publisher(session, "probe/request")
    end = time.monotonic() + a.seconds

    def loop(pub) -> None:
        n = 0
        while time.monotonic() < end:
            pub.put(str(n))
            n += 1
            time.sleep(a.period_ms / 1e3)

    threads = [threading.Thread(target=loop, args=(p,), daemon=True) for p in (sample, request)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(a.seconds + 30)
    return 0


def _sub(session, a: argparse.Namespace) -> int:
    lock = threading.Lock()
    counts = {"sample": 0, "request": 0, "request_max": -1}

    def on_sample(_s) -> None:
        with lock:
            counts["sample"] += 1

    def on_request(s) -> None:
        with lock:
            counts["request"] += 1
            counts["request_max"] = max(counts["request_max"], int(s.payload.to_string()))

    subs = [
        session.declare_subscriber("probe/sample", on_sample),
        session.declare_subscriber("probe/request", on_request),
    ]
    t0 = time.monotonic()
    print(json.dumps({"ready": True}), flush=True)
    while time.monotonic() - t0 < a.seconds:
        time.sleep(a.window_ms / 1e3)
        with lock:
            line = {"t": round(time.monotonic() - t0, 3), **counts}
            counts["sample"] = counts["request"] = 0
        print(json.dumps(line), flush=True)
    del subs
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
