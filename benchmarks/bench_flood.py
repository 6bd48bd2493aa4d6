"""A flood on the follower's command key: what it costs the agents' loops (issue 13).

Brings up the xm430_pair rig (router, coordinator, `igbt emulate` buses and `igbt agent`
processes on loopback), lets it teleoperate, then puts well-formed ArmCommands (a foreign
instance, so the agent refuses them) on ``igbt/<rig>/follower/command`` as fast as one
process can for ``--seconds``. Prints the message rate, each agent's tick rate during and
after the flood (median and minimum of the published ``tick_rate_hz``), latched faults,
and how long the follower takes to run at 95 % of its rate again.

Run it from a checkout: ``.venv/bin/python benchmarks/bench_flood.py [--seconds 3]``; with
``PYTHONPATH=<another checkout>`` the same script measures that code (the baseline of
docs/reliability.md).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(os.environ.get("PYTHONPATH", "").split(os.pathsep)[0] or Path(__file__).resolve().parent.parent)
sys.path.insert(0, str(ROOT / "tests" / "support"))

from rig_runner import RigRun, free_tcp_port

from agents import messages as wire


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    print(
        f"code under test: {Path(wire.__file__).resolve().parent.parent}; load average "
        f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    with RigRun(
        ROOT / "configs" / "xm430_pair.toml", f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True
    ) as run:
        obs = run.observer
        time.sleep(1.0)
        quiet = {a: obs.states[a].tick_rate_hz for a in ("leader", "follower")}
        pub = obs.session.declare_publisher(wire.key(run.rig.name, "follower", "command"))
        payload = wire.encode(
            wire.ArmCommand(
                seq=1,
                stamp_ns=time.time_ns(),
                arm="follower",
                servo="position",
                goal_position_rad=[0.0],
                goal_current_a=[1.0],
            )
        )
        sent, faults = 0, set()
        rates: dict[str, list[float]] = {"leader": [], "follower": []}
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.seconds:
            for _ in range(200):
                pub.put(payload)
            sent += 200
            for arm, hist in rates.items():
                st = obs.states[arm]
                hist.append(st.tick_rate_hz)
                if st.fault:
                    faults.add(f"{arm}: {st.fault}")
        flood_s = time.monotonic() - t0
        t_end = time.monotonic()
        back_s = None
        while time.monotonic() - t_end < 10.0:
            if obs.states["follower"].tick_rate_hz >= 0.95 * quiet["follower"]:
                back_s = time.monotonic() - t_end
                break
            time.sleep(0.02)
        print(f"flood: {sent} commands in {flood_s:.1f} s = {sent / flood_s / 1e3:.0f} k/s")
        for arm, hist in rates.items():
            print(
                f"{arm:8s} quiet {quiet[arm]:6.0f} Hz, during the flood median {statistics.median(hist):6.0f} Hz, "
                f"min {min(hist):6.0f} Hz"
            )
        print(
            f"latched faults: {sorted(faults) or 'none'}; follower back at 95 % of its rate "
            f"{f'after {back_s:.2f} s' if back_s is not None else 'not within 10 s'}; "
            f"rejected by the follower so far: {obs.states['follower'].rejected}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
