"""Wall time of the default `igbt papersim` run (Table I, 3 methods x 2 rates, 2 s at 10 kHz).

Goal (issue 2): under 2 s on the 2-core machine. Prints median and p99 over N runs.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from server.papersim.metrics import compute_metrics
from server.papersim.sim import PaperSimParams, simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=7)
    n = ap.parse_args().runs
    params = PaperSimParams()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        traces = simulate(params)
        [compute_metrics(t, params.contact_time_s) for t in traces]
        times.append(time.perf_counter() - t0)
    print(
        f"papersim default run: n={n} median={statistics.median(times):.3f} s "
        f"p99={np.percentile(times, 99):.3f} s min={min(times):.3f} s"
    )


if __name__ == "__main__":
    main()
