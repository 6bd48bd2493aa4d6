"""What TLS, mutual TLS and the ACL cost: ArmCommand-sized round trips through a router on loopback.

A "coordinator" client puts a command-sized message, an "agent" client echoes it back on its
state key; the round trip (two hops through the router each way) is timed for plain TCP,
TLS, mTLS and mTLS + the shipped ACL (configs/zenoh/), with certificates made by `igbt certs`.
Prints median and p99 per setup. Loopback on a shared machine: compare setups, not absolutes.

    .venv/bin/python benchmarks/bench_zenoh_security.py [--n 2000] [--rounds 3]
"""

from __future__ import annotations

import argparse
import shutil
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents import messages as wire
from agents.zenoh_session import ZenohConfig, open_session
from server.certs_cli import CertsConfig
from server.certs_cli import main as make_certs

CONFIGS = Path(__file__).resolve().parent.parent / "configs" / "zenoh"
SETUPS = {  # name -> (router config, client config, identity?)
    "tcp": (None, None, False),
    "tls": ("router-tls.json5", "client-tls.json5", False),
    "mtls": ("router-mtls.json5", "client-mtls.json5", True),
    "mtls+acl": ("router-acl.json5", "client-mtls.json5", True),
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(d: Path, setup: str, n: int) -> np.ndarray:
    router_cfg, client_cfg, ident = SETUPS[setup]
    proto = "tcp" if router_cfg is None else "tls"
    host = "127.0.0.1" if router_cfg is None else "localhost"
    ep = f"{proto}/{host}:{free_port()}"
    router = open_session(
        ZenohConfig(mode="router", listen=(ep,), config_file=str(d / router_cfg) if router_cfg else None)
    )

    def client(name: str):
        o = (
            (
                f'transport/link/tls/connect_certificate:"{d}/certs/{name}.pem"',
                f'transport/link/tls/connect_private_key:"{d}/certs/{name}.key"',
            )
            if ident
            else ()
        )
        return open_session(
            ZenohConfig(connect=(ep,), config_file=str(d / client_cfg) if client_cfg else None, overrides=o)
        )

    coord, agent = client("coordinator"), client("follower")
    echo = agent.declare_publisher(wire.key("b", "follower", "state"), express=True)
    agent.declare_subscriber(wire.key("b", "follower", "command"), lambda s: echo.put(s.payload.to_bytes()))
    got = threading.Event()
    coord.declare_subscriber(wire.key("b", "follower", "state"), lambda s: got.set())
    pub = coord.declare_publisher(wire.key("b", "follower", "command"), express=True)
    payload = wire.encode(
        wire.ArmCommand(
            seq=1, stamp_ns=0, arm="follower", servo="position", goal_position_rad=[0.1] * 6, goal_current_a=[1.0] * 6
        )
    )
    time.sleep(0.5)
    rtt = []
    for i in range(n + 50):
        got.clear()
        t0 = time.perf_counter_ns()
        pub.put(payload)
        if not got.wait(1.0):
            continue
        if i >= 50:
            rtt.append(time.perf_counter_ns() - t0)
    for s in (coord, agent, router):
        s.close()
    return np.array(rtt) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        make_certs(CertsConfig(out=str(d / "certs"), clients=("coordinator", "follower")))
        for f in CONFIGS.glob("*.json5"):
            shutil.copy(f, d)
        print(f"round trip coordinator -> router -> agent -> router -> coordinator, {args.n} samples")
        for r in range(args.rounds):  # interleaved rounds: a shared machine's load drifts
            for setup in SETUPS:
                us = measure(d, setup, args.n)
                print(
                    f"  round {r + 1} {setup:<9} median {np.median(us):7.0f} us   "
                    f"p99 {np.percentile(us, 99):7.0f} us   ({len(us)} of {args.n} answered)"
                )


if __name__ == "__main__":
    main()
