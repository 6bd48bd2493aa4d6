"""The emulator's claim on the CPU: a servo answers from its own microcontroller whatever the host
does, so the process that stands in for it asks the OS to run before ordinary work.

On a loaded 2-core machine (a CPU hog on each core, at the default nice 0) an emulator at
nice 0 answered 10-22 % of instructions later than 2 ms; at nice -10 0.2 % (docs/performance.md,
"Emulator answer time under load"). Raising the priority needs root, ``CAP_SYS_NICE`` or a
``nice`` entry in /etc/security/limits.conf; without it the emulator runs at the priority it
was given and says so once.
"""

from __future__ import annotations

import logging
import os

DEFAULT_NICE = -10
"""The nice value ``igbt emulate`` asks for (``--nice``); 0 leaves the scheduler's default."""

logger = logging.getLogger(__name__)


def claim_cpu(nice: int = DEFAULT_NICE) -> int:
    """Set this process's nice value to ``nice`` (never lower its priority below what it has);
    returns the nice value it runs at."""
    current = os.getpriority(os.PRIO_PROCESS, 0)
    if nice >= current:
        return current
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except PermissionError:
        logger.warning(
            "running at nice %d, not %d: raising the priority needs root or CAP_SYS_NICE (e.g. "
            "`sudo setcap cap_sys_nice+ep \"$(readlink -f .venv/bin/python)\"`, or a 'nice' entry in "
            "/etc/security/limits.conf); under CPU load answers may then come late",
            current,
            nice,
        )
        return current
    return nice
