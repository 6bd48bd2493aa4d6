"""Bad command-line inputs give one line naming the problem, not a traceback (issue 13).

The findings as reported (``igbt record --dataset FILE``, ``igbt dataset info FILE``,
``--connect garbage``) run the real ``igbt`` in subprocesses. What the audit of every command
turned up (ports, rates, durations, missing files, folders given for files, endpoints) is all
refused while parsing, so it runs through ``server.cli.main`` in this process: the same code
path without twenty interpreter starts. ``igbt ui --port 70000`` is in tests/test_ui_origin.py.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from agents import cli_types

pytestmark = pytest.mark.slow  # real processes or long simulations: not in make test-fast

ROOT = Path(__file__).resolve().parent.parent
RIG = "configs/xm430_pair.toml"


def igbt(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "server.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    (d / "afile").write_text("not a dataset\n")
    (d / "folder").mkdir()
    (d / "ds" / "meta").mkdir(parents=True)
    (d / "ds" / "meta" / "info.json").write_text("{}")  # looks like a dataset to the parser
    return d


def findings(d: Path) -> list[tuple[tuple[str, ...], tuple[str, ...]]]:
    """The findings of issue 13 as reported: (argv, words the one error line must hold). Real subprocesses."""
    f = str(d / "afile")
    return [
        (("record", "--config", RIG, "--dataset", f, "--task", "t"), ("--dataset", "is a file", "folder")),
        (("dataset", "info", f), ("is a file", "dataset's folder")),
        (("ui", "--config", RIG, "--connect", "garbage"), ("--connect", "garbage", "tcp/HOST:PORT")),
        (("agent", "--config", RIG, "--arm", "leader", "--connect", "garbage"), ("--connect", "tcp/HOST:PORT")),
    ]


def audit(d: Path) -> list[tuple[tuple[str, ...], tuple[str, ...] | None]]:
    """What the audit of every command turned up; all refused while parsing, so run in this process."""
    f, folder = str(d / "afile"), str(d / "folder")
    return [
        (
            ("record", "--config", RIG, "--dataset", folder, "--task", "t", "--connect", "garbage"),
            ("--connect", "tcp/HOST:PORT"),
        ),
        (("dataset", "info", folder), ("not a LeRobot dataset", "meta/info.json")),
        (("dataset", "info", str(d / "missing")), ("missing",)),
        (("replay", "--dataset", f), ("--dataset", "is a file")),
        (("replay", "--dataset", str(d / "ds"), "--speed", "0"), ("--speed",)),
        (("coordinator", "--config", RIG, "--connect", "tcp/127.0.0.1"), ("--connect", "tcp/HOST:PORT")),
        (("router", "--listen", "tcp/127.0.0.1:99999"), ("--listen", "99999", "0..65535")),
        (("ui", "--config", RIG, "--connect", "smoke/127.0.0.1:7447"), ("unknown protocol", "smoke")),
        (("ui", "--config", folder), ("--config", "is a folder")),
        (("ui", "--config", RIG, "--port", "0"), ("--port", "1..65535")),
        (("ui", "--config", RIG, "--nice", "-5"), ("--nice", "0..19")),
        (("ui", "--config", RIG, "--allow-host", "evil host"), ("--allow-host",)),
        (("coordinator", "--config", str(d / "missing.toml")), ("--config", "no such file")),
        (("record", "--config", RIG, "--dataset", folder, "--task", "t", "--fps", "0"), ("--fps",)),
        (("record", "--config", RIG, "--dataset", folder, "--task", "t", "--episode-time", "-1"), ("--episode-time",)),
        (("emulate", "--rig", "xm430_pair", "--arm", "leader", "--link", str(d / "x"), "--baud", "0"), ("--baud",)),
        (("bench", "--seconds", "0"), ("--seconds", "above 0")),
        (("soak", "--rate-hz", "nan"), ("--rate-hz", "finite")),
        (("certs", "--out", f), ("--out", "is a file")),
        (("ui", "--config", RIG, "--allow-host", "lab.example", "--connect", "tcp/[::1]:7447"), None),  # parses
    ]


def _problems(argv, words, code, stderr: str, stdout: str = "") -> list[str]:
    lines = stderr.strip().splitlines()
    why = []
    if code == 0:
        why.append("exit code 0")
    if "Traceback" in stderr + stdout:
        why.append("a traceback")
    if len(lines) != 1:
        why.append(f"{len(lines)} lines on stderr")
    elif not all(w in lines[0] for w in words):
        why.append(f"the line does not name {words}")
    return [f"igbt {' '.join(argv)}: {', '.join(why)}:\n{stderr}{stdout}"] if why else []


def test_the_findings_are_one_line_naming_the_problem(paths):
    todo = findings(paths)
    with ThreadPoolExecutor(max_workers=len(todo)) as pool:
        results = list(pool.map(lambda c: igbt(*c[0]), todo))
    problems = [
        p for (argv, words), r in zip(todo, results) for p in _problems(argv, words, r.returncode, r.stderr, r.stdout)
    ]
    assert not problems, "\n".join(problems)


def test_every_bad_input_the_audit_found_is_one_line_naming_it(paths, capsys):
    from server import cli

    problems = []
    for argv, words in audit(paths):
        if words is None:  # a good command line: it parses (running it is not for here)
            cli.build_parser(list(argv)).parse_args(list(argv))
            continue
        with pytest.raises(SystemExit) as exit_info:
            cli.main(list(argv))
        err = capsys.readouterr()
        problems += _problems(argv, words, exit_info.value.code, err.err, err.out)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    "text",
    [
        "tcp/127.0.0.1:7447",
        "tcp/[::1]:7447",
        "tls/lab-pc.example:7447",
        "udp/192.0.2.10:7447",
        "quic/lab:7447?prio=1",
        "tcp/0.0.0.0:7447#iface=lo",
        "unixsock-stream//tmp/zenoh.sock",
    ],
)
def test_good_zenoh_endpoints_pass(text):
    assert cli_types.zenoh_endpoint(text) == text


@pytest.mark.parametrize(
    "text",
    [
        "garbage",
        "tcp/",
        "tcp/host",
        "tcp/:7447",
        "tcp/host:0",
        "tcp/host:70000",
        "tcp/host:-1",
        "tcp/ho st:7447",
        "http/host:80",
    ],
)
def test_bad_zenoh_endpoints_fail(text):
    with pytest.raises(argparse.ArgumentTypeError):
        cli_types.zenoh_endpoint(text)


def test_a_listener_may_take_any_free_port():
    assert cli_types.zenoh_listen_endpoint("tcp/127.0.0.1:0") == "tcp/127.0.0.1:0"


@pytest.mark.parametrize(
    "fn,text",
    [
        (cli_types.port, "0"),
        (cli_types.port, "65536"),
        (cli_types.port, "x"),
        (cli_types.positive_float, "0"),
        (cli_types.positive_float, "inf"),
        (cli_types.non_negative_int, "-1"),
        (cli_types.int_range(0, 19), "20"),
    ],
)
def test_number_types_refuse_out_of_range(fn, text):
    with pytest.raises(argparse.ArgumentTypeError):
        fn(text)
