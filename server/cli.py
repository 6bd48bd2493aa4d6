"""The ``igbt`` command line: a thin shim that dispatches to each command's module.

Every command lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int`` (its docstring is the command's description); ``run`` turns the parsed
flags into a typed config and calls the module's pure ``main(config)``.
Modules are imported only when their command runs, so ``igbt --help`` is fast
and a missing optional dependency only affects its own command.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence

from agents import logs
from agents.errors import IgbtError

# command name -> module. Hardware-side commands live in agents/, the rest in server/.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("server.demo", "run the whole system on an emulated rig"),
    "papersim": ("server.papersim.cli", "reproduce the paper's numerical simulation (Sec. IV-A)"),
    "paper-report": ("server.papersim.report", "regenerate docs/paper-reproduction.md"),
    "experiment": ("server.experiments.cli", "the paper's actuator-module experiment through the whole stack"),
    "agent": ("agents.agent_cli", "run the agent that owns one arm's bus"),
    "coordinator": ("server.coordinator_cli", "couple leaders and followers (SPBT, FRBT, IGBT)"),
    "bench": ("server.bench", "measure loop rates, jitter, latency and CPU of the running system"),
    "soak": ("server.soak", "run an emulated rig for minutes with random faults; memory, rate, latency"),
    "netbench": ("server.netbench.cli", "teleop across impaired networks: delay x loss per transport (root)"),
    "attack": ("server.attack", "attack an emulated rig with hostile traffic (issue 13); verdict per trial"),
    "router": ("server.router_cli", "run a Zenoh router for a rig's processes"),
    "certs": ("server.certs_cli", "make a lab's TLS certificates for Zenoh (CA, router, one per process)"),
    "ui": ("server.ui.ui_cli", "serve the browser UI of a rig"),
    "emulate": ("agents.sim.emulate_cli", "serve an emulated Dynamixel bus on a pty"),
    "calibrate": ("agents.calibration_cli", "record joint offsets and directions of an arm"),
    "scan": ("agents.dynamixel.scan_cli", "list the motors on a Dynamixel bus"),
    "doctor": ("agents.dynamixel.doctor_cli", "check a serial port and its motors, print fixes"),
    "record": ("server.recording.record_cli", "record demonstrations into a LeRobot dataset"),
    "dataset": ("server.recording.dataset_cli", "inspect a recorded LeRobot dataset (info)"),
    "replay": ("server.recording.replay_cli", "replay a recorded episode in the browser (and on the follower)"),
    "rollout": ("server.rollout", "roll a scripted policy out on a rig's follower, through the agents' safety"),
}

LOGGED_COMMANDS = frozenset(
    {
        "agent",
        "coordinator",
        "router",
        "ui",
        "emulate",
        "record",
        "replay",
        "rollout",
        "demo",
        "soak",
        "bench",
        "attack",
        "experiment",
        "netbench",
    }
)
"""The long-running commands: they take --log-level and --log-json (agents/logs.py), and a child
``igbt`` process of theirs gets the same flags (server/launcher.py's igbt_argv)."""


def process_name(args: argparse.Namespace) -> str:
    """The name a command's process logs under: the arm's for an agent, ``emulate-<arm>`` for an
    emulated bus, the command's otherwise."""
    arm = getattr(args, "arm", None)
    if args.command == "agent" and arm:
        return arm
    if args.command == "emulate" and arm:
        return f"emulate-{arm}"
    return args.command


def add_log_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("logging")
    g.add_argument(
        "--log-level",
        choices=logs.LEVELS,
        default=logs.DEFAULT_LEVEL,
        help=f"the least important log records shown (default {logs.DEFAULT_LEVEL})",
    )
    g.add_argument(
        "--log-json",
        action="store_true",
        help="log one JSON object a line on stderr (time, level, process, logger, message) for a log collector",
    )


class OneLineParser(argparse.ArgumentParser):
    """Usage errors on one line (what is wrong, where to look), not the usage block and then the error."""

    def error(self, message: str):
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)


def package_version() -> str:
    """The installed distribution's version (pyproject.toml's), or the checkout's pyproject.toml."""
    from importlib import metadata

    try:
        return metadata.version("igbt-teleop")
    except metadata.PackageNotFoundError:  # run from a checkout that is not installed
        import re
        from pathlib import Path

        pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
        found = re.search(r'^version = "([^"]+)"', pyproject.read_text(), re.M) if pyproject.is_file() else None
        return found.group(1) if found else "unknown"


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="igbt",
        description="Input-Gated Bilateral Teleoperation for Dynamixel arms.",
    )
    parser.add_argument("--version", action="version", version=f"igbt-teleop {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = argv[0] if argv and not argv[0].startswith("-") else None
    for name, (module_name, help_line) in COMMANDS.items():
        if name == wanted:
            module = importlib.import_module(module_name)
            p = sub.add_parser(
                name, help=help_line, description=module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
            )
            module.add_arguments(p)
            if name in LOGGED_COMMANDS:
                add_log_arguments(p)
            p.set_defaults(_run=module.run)
        else:
            # Listed in --help without importing the module.
            sub.add_parser(name, help=help_line, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_list)
    args = parser.parse_args(args_list)
    run = getattr(args, "_run", None)
    if run is None:
        parser.print_help()
        return 2
    return guarded(f"igbt {args.command}", run, args)


def run_tool(prog: str, tool_main: Callable[[], int | None]) -> int:
    """A maintainer tool's ``__main__`` (``python -m server.tools.ff_check``): the same error
    handling as every ``igbt`` command."""
    return guarded(prog, tool_main)


def guarded(prog: str, fn: Callable[..., int | None], *args) -> int:
    """Run a command; its errors become one line on stderr and an exit status (1; 130 on Ctrl+C).
    The one place that decides how every command and tool reports a failure, and that sets up its
    logging (agents/logs.py: the command's --log-level and --log-json, if it has them)."""
    parsed = args[0] if args and isinstance(args[0], argparse.Namespace) else None
    if parsed is not None and getattr(parsed, "command", None):
        logs.setup(
            process_name(parsed), getattr(parsed, "log_level", logs.DEFAULT_LEVEL), getattr(parsed, "log_json", False)
        )
    else:  # a maintainer tool: its module's name
        logs.setup(prog.split()[-1].rsplit(".", 1)[-1])
    try:
        return int(fn(*args) or 0)
    except IgbtError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        # A file or folder the command was pointed at (missing, a folder instead of a file, not
        # writable...) that no check caught before: one line naming it, not a traceback.
        # IGBT_TRACEBACK=1 shows the traceback (for a bug report).
        if os.environ.get("IGBT_TRACEBACK"):
            raise
        if exc.filename:
            line = f"{exc.strerror or exc}: {exc.filename}; check the path and its permissions"
        else:
            line = f"{exc}; check the device or file the command was given"
        print(f"{prog}: error: {line} (IGBT_TRACEBACK=1 shows where it happened)", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
