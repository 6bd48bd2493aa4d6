"""Per-process wall-clock offsets for the tests: a machine whose clock is set wrong, in one process.

:func:`build` compiles clock_skew.c (beside this file) once per source into a cache folder;
:class:`Skew` is one process's offset, a file the library reads (at most every 10 ms), so
:meth:`Skew.set` steps the wall clock of a running process. :meth:`Skew.env` is what to put in
that process's environment. Needs a C compiler (``cc``); :func:`unavailable` says why not.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SOURCE = Path(__file__).resolve().parent / "clock_skew.c"
CACHE = Path(tempfile.gettempdir()) / "igbt-clock-skew"


def unavailable() -> str:
    """Why the library cannot be built here ('' when it can)."""
    if not sys.platform.startswith("linux"):
        return "the clock-skew library needs Linux (LD_PRELOAD)"
    if shutil.which("cc") is None:
        return "no C compiler (`cc`) to build tests/support/clock_skew.c (apt-get install -y gcc libc6-dev)"
    return ""


def build() -> Path:
    """The shared library, built if this source has not been built yet."""
    digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:12]
    out = CACHE / f"libclockskew-{digest}.so"
    if out.exists():
        return out
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".{os.getpid()}.tmp")
    proc = subprocess.run(
        ["cc", "-shared", "-fPIC", "-O2", "-Wall", "-o", str(tmp), str(SOURCE), "-ldl"],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"could not build {SOURCE.name}: {proc.stderr.strip()}")
    os.replace(tmp, out)
    return out


class Skew:
    """One process's wall-clock offset, in a file under ``folder``."""

    def __init__(self, folder: str | Path, name: str, offset_ns: int, library: Path) -> None:
        self.path = Path(folder) / f"{name}.skew"
        self.library = library
        self.offset_ns = 0
        self.set(offset_ns)

    def set(self, offset_ns: int) -> None:
        """Step the process's wall clock to ``offset_ns`` from the real one (applied within ~10 ms)."""
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(f"{int(offset_ns)}\n")
        os.replace(tmp, self.path)
        self.offset_ns = int(offset_ns)

    def env(self) -> dict[str, str]:
        return {"LD_PRELOAD": str(self.library), "IGBT_CLOCK_SKEW_FILE": str(self.path)}

    def argv(self, argv: list[str]) -> list[str]:
        """``argv`` run with this offset (through ``env``, so it survives ``ip netns exec``)."""
        return ["env", *(f"{k}={v}" for k, v in self.env().items()), *argv]
