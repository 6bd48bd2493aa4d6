"""One logging set-up for every igbt process (``server/cli.py`` calls :func:`setup` before a command runs).

Every module logs through ``logging.getLogger(__name__)``; this module puts the process's name on
every record (``record.process_name``: the arm's name for an agent, ``coordinator``, ``router``,
``ui``, ``emulate-<arm>``...) and writes it to stderr, either as text or as one JSON object a line:

- text (the default): ``[<process>] <message>``, the console lines the commands always printed
  (``[follower] loop late by 1.4 ms ...``); an exception's traceback follows its message.
- JSON lines (``--log-json``, for a lab's log collector): ``{"time": "2025-01-31T12:00:00.123Z",
  "level": "warning", "process": "follower", "logger": "agents.agent", "message": "...",
  "exception": "Traceback ..."}`` (``exception`` only when there is one).

``--log-level`` (debug, info, warning, error; default info) applies to igbt's own loggers
(``agents.*``, ``server.*``); other libraries' loggers show warnings and errors only (at
``--log-level error``, errors only). :func:`child_args` gives the flags that pass the same set-up on
to a child ``igbt`` process.

What a command prints for its user (tables, reports, banners other processes wait for) stays
``print`` on stdout; logs are diagnostics.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from typing import TypedDict

LEVELS = ("debug", "info", "warning", "error")
DEFAULT_LEVEL = "info"
OWN_LOGGERS = ("agents", "server")
"""igbt's packages: their loggers log at the chosen level."""


class _State(TypedDict):
    process: str
    level: str
    json: bool


_state: _State = {"process": "igbt", "level": DEFAULT_LEVEL, "json": False}
_handler: logging.Handler | None = None


class ProcessName(logging.Filter):
    """Sets ``record.process_name`` to this process's name (see :func:`set_process`)."""

    def filter(self, record: logging.LogRecord) -> bool:
        record.process_name = _state["process"]
        return True


class TextFormatter(logging.Formatter):
    """``[<process>] <message>``; a traceback, if any, on the lines after it."""

    def format(self, record: logging.LogRecord) -> str:
        line = f"[{getattr(record, 'process_name', _state['process'])}] {record.getMessage()}"
        extra = _exception_text(self, record)
        return f"{line}\n{extra}" if extra else line


class JsonFormatter(logging.Formatter):
    """One JSON object a line: time (ISO 8601, UTC), level, process, logger, message[, exception]."""

    def format(self, record: logging.LogRecord) -> str:
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
        out = {
            "time": f"{stamp}.{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "process": getattr(record, "process_name", _state["process"]),
            "logger": record.name,
            "message": record.getMessage(),
        }
        extra = _exception_text(self, record)
        if extra:
            out["exception"] = extra
        return json.dumps(out, ensure_ascii=False)


def _exception_text(fmt: logging.Formatter, record: logging.LogRecord) -> str:
    parts = []
    if record.exc_info:
        if not record.exc_text:
            record.exc_text = fmt.formatException(record.exc_info)
        parts.append(record.exc_text)
    if record.stack_info:
        parts.append(fmt.formatStack(record.stack_info))
    return "\n".join(parts)


class StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time of each record (a test's capture, a
    redirected stream), never to a stream that was closed since the set-up."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


def level_number(name: str) -> int:
    if name not in LEVELS:
        raise ValueError(f"log level {name!r}: give one of {', '.join(LEVELS)}")
    return getattr(logging, name.upper())


def setup(process_name: str, level: str = DEFAULT_LEVEL, json_lines: bool = False) -> None:
    """Log this process's records to stderr under ``process_name``; calling it again replaces the
    set-up (the process name, level and format of the last call hold)."""
    global _handler
    number = level_number(level)
    _state.update({"process": process_name, "level": level, "json": bool(json_lines)})
    root = logging.getLogger()
    for handler in [h for h in root.handlers if isinstance(h, StderrHandler)]:  # an earlier set-up's
        root.removeHandler(handler)
    _handler = StderrHandler()
    _handler.addFilter(ProcessName())
    _handler.setFormatter(JsonFormatter() if json_lines else TextFormatter())
    root.addHandler(_handler)
    root.setLevel(max(number, logging.WARNING))
    for name in OWN_LOGGERS:
        logging.getLogger(name).setLevel(number)
    logging.captureWarnings(True)


def set_process(process_name: str) -> None:
    """Rename this process in its log records (e.g. once a command knows its arm)."""
    _state["process"] = process_name


def process_name() -> str:
    return _state["process"]


def child_args() -> list[str]:
    """The flags that give a child ``igbt`` command this process's log level and format (none
    when both are the defaults)."""
    args = [] if _state["level"] == DEFAULT_LEVEL else ["--log-level", _state["level"]]
    return args + (["--log-json"] if _state["json"] else [])
