"""server.launcher: every child is stopped, recorders first, unknown kinds before the router."""

from __future__ import annotations

import sys

from server.launcher import Child, Launcher

SCRIPT = (
    "import signal, sys, time\n"
    "signal.signal(signal.SIGINT, lambda *a: (print('bye', flush=True), sys.exit(0)))\n"
    "print('ready', flush=True)\n"
    "time.sleep(60)\n"
)


def test_stop_reaches_every_kind_in_the_safe_order(monkeypatch):
    order: list[str] = []
    real_stop = Child.stop

    def stop(self, *a, **kw):
        order.append(self.name)
        return real_stop(self, *a, **kw)

    monkeypatch.setattr(Child, "stop", stop)
    la = Launcher(echo=False)
    for kind, name in (("router", "router"), ("agent", "leader"), ("replay", "replay"), ("record", "record")):
        child = Child(name, [sys.executable, "-c", SCRIPT], lambda line: line == "ready", echo=False)
        child.wait_ready(20)
        la.children.append((kind, child))
    codes = la.stop()
    assert order == ["record", "leader", "replay", "router"]
    assert set(codes) == {"record", "leader", "replay", "router"}
    assert all(c.proc.poll() is not None for _, c in la.children), "a child was left running"
    assert la.stop() == {}  # idempotent
