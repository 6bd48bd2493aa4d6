"""Debian's headless chromium through Playwright, for the browser tests, the UI benchmark and the
README screenshot. Never `playwright install`: the browser is /usr/bin/chromium (apt).

Headless chromium renders the 3D view in software (SwiftShader), which costs a core or more.
On a small machine that would starve the emulated buses of the rig under test, which a user's
browser (on a GPU, often on another machine) never does. So :func:`launch` lowers the
priority of Playwright's driver before it starts chromium, and a watcher thread keeps every
chromium thread at that niceness (as root chromium raises some of its own threads, e.g. to -8).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--use-gl=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
BROWSER_NICE = 10
"""Niceness of the Playwright driver and therefore of chromium."""


def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            ppid = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid:
            out.append(int(p.name))
    return out


def renice_tree(pid: int, nice: int) -> int:
    """Set every thread of ``pid`` and of its descendants to ``nice``; how many threads."""
    count = 0
    for child in [pid, *_children(pid)]:
        if child != pid:
            count += renice_tree(child, nice)
            continue
        for task in Path(f"/proc/{pid}/task").glob("*"):
            try:
                os.setpriority(os.PRIO_PROCESS, int(task.name), nice)
                count += 1
            except (OSError, ValueError):
                pass
    return count


def _drivers() -> list[int]:
    """Playwright's driver processes (node) started by this process (not the rig's children)."""
    out = []
    for child in _children(os.getpid()):
        try:
            if b"playwright" in Path(f"/proc/{child}/cmdline").read_bytes():
                out.append(child)
        except OSError:
            pass
    return out


def _keep_niced(nice: int, period_s: float = 0.5) -> None:
    """Until Playwright's driver is gone (no Playwright call here: its objects are not thread-safe)."""
    while True:
        drivers = _drivers()
        if not drivers:
            return
        for driver in drivers:
            renice_tree(driver, nice)
        threading.Event().wait(period_s)


def launch(playwright, nice: int = BROWSER_NICE):
    """Start /usr/bin/chromium headless with the flags this machine needs, at low priority."""
    for driver in _drivers():  # started by sync_playwright()
        renice_tree(driver, nice)
    browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
    if nice:
        threading.Thread(target=_keep_niced, args=(nice,), name="renice-chromium", daemon=True).start()
    return browser


def browser_pids() -> list[int]:
    """PIDs of every running chromium process (for CPU accounting)."""
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if "chromium" in (p / "comm").read_text():
                    out.append(int(p.name))
            except OSError:
                pass
    return out
