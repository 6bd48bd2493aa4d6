"""The product as a user installs it: a wheel built from this checkout, installed (not editable)
into a fresh virtualenv and run from a folder that is not the checkout.

The fresh virtualenv takes the third-party dependencies from .venv's site-packages through a
``.pth`` file (so the test needs no download and runs in seconds). A ``.pth`` line only adds a
folder to ``sys.path``; of the ``.pth`` files inside that folder only those of dependencies are
copied in (pin's), never .venv's editable finder of this checkout, so ``agents`` and ``server``
can come only from the wheel, which a test checks. The wheel build itself runs pip's isolated build (setuptools from
the package registry or pip's cache).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import sysconfig
import time
import urllib.request
from pathlib import Path

import pytest
import tomllib
from rig_runner import free_tcp_port

from agents import resources

pytestmark = [pytest.mark.slow, pytest.mark.system]

REPO = Path(__file__).resolve().parent.parent


def test_every_code_package_is_in_the_wheel_list() -> None:
    """pyproject.toml lists the packages by hand (the data folders are mapped in): a new
    subpackage that is not listed would be missing from the wheel."""
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        str(p.parent.relative_to(REPO)).replace("/", ".")
        for top in ("agents", "server")
        for p in (REPO / top).rglob("__init__.py")
    }
    assert found - listed == set(), (
        f"add these packages to [tool.setuptools] packages in pyproject.toml: {sorted(found - listed)}"
    )


def test_the_shipped_data_is_found_through_importlib_resources() -> None:
    assert resources.shipped_rigs() == sorted(p.stem for p in (REPO / "configs").glob("*.toml"))
    assert (resources.web_assets_dir() / "logo.svg").is_file()
    assert resources.zenoh_template("client-mtls.json5").is_file()
    assert not resources.is_installed_data(resources.shipped_config("koch")), "a checkout is not an install"


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("wheel")
    dist = root / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(REPO)],
        check=True,
        cwd=root,
        timeout=600,
    )
    wheels = list(dist.glob("igbt_teleop-*.whl"))
    assert len(wheels) == 1, wheels
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    site = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    deps = Path(sysconfig.get_paths()["purelib"])
    lines = [str(deps)] + [
        line
        for pth in sorted(deps.glob("*.pth"))  # e.g. pin's cmeel.pth, not the editable
        if not pth.name.startswith(("__editable__", "distutils-"))
        for line in pth.read_text().splitlines()
    ]
    (Path(site) / "igbt_deps_from_dot_venv.pth").write_text("\n".join(lines) + "\n")
    subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheels[0])], check=True, timeout=300
    )
    elsewhere = root / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["IGBT_TELEOP_HOME"] = str(root / "home")
    return {
        "venv": venv,
        "py": py,
        "igbt": venv / "bin" / "igbt",
        "cwd": elsewhere,
        "env": env,
        "wheel": wheels[0],
        "site": Path(site),
    }


def _run(inst: dict, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(inst["igbt"]), *args], cwd=inst["cwd"], env=inst["env"], capture_output=True, text=True, timeout=timeout
    )


def test_the_wheel_carries_rigs_urdfs_zenoh_templates_and_web_assets(installed) -> None:
    import zipfile

    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    for rig in (REPO / "configs").glob("*.toml"):
        assert f"igbt_configs/{rig.name}" in names
    for urdf in (REPO / "configs" / "urdf").glob("*.urdf"):
        assert f"igbt_configs/urdf/{urdf.name}" in names
    for template in (REPO / "configs" / "zenoh").glob("*.json5"):
        assert f"igbt_configs/zenoh/{template.name}" in names
    assert "igbt_web_assets/logo.svg" in names
    core = [n for n in names if n.startswith("agents/sim/_physics_core") and n.endswith(".so")]
    assert core, "the wheel has no compiled physics core (agents/sim/_physics_core.c: a C compiler?)"
    wire = [n for n in names if n.startswith("agents/dynamixel/_wire_core") and n.endswith(".so")]
    assert wire, "the wheel has no compiled CRC (agents/dynamixel/_wire_core.c: a C compiler?)"
    assert not [n for n in names if "certs/" in n or ".calibration/" in n], "keys or calibrations in the wheel"
    probe = subprocess.run(
        [
            str(installed["py"]),
            "-c",
            "import agents, server; from agents import resources; from agents.sim import _physics_core; "
            "from agents.dynamixel import _wire_core; "
            "print(agents.__file__); print(server.__file__); print(resources.configs_dir()); "
            "print(_physics_core.__file__); print(_wire_core.__file__); "
            "print(resources.is_installed_data(resources.shipped_config('koch')))",
        ],
        cwd=installed["cwd"],
        env=installed["env"],
        capture_output=True,
        text=True,
        check=True,
    )
    lines = probe.stdout.split()
    for path in lines[:5]:
        assert path.startswith(str(installed["site"])), f"not the installed wheel: {probe.stdout}"
    assert lines[5] == "True"


def test_papersim_runs_from_the_wheel(installed) -> None:
    out = installed["cwd"] / "papersim.json"
    r = _run(installed, "papersim", "--f1", "100", "--duration", "1.0", "--contact-time", "0.5", "--json", str(out))
    assert r.returncode == 0, r.stderr
    result = json.loads(out.read_text())
    assert result, "papersim wrote no result"


def test_a_shipped_rig_runs_from_the_wheel_with_ui_and_recorder(installed) -> None:
    """`igbt demo --rig koch` from another folder: emulators, agents, coordinator and UI come
    up from the wheel; the page and its logo are served; `igbt record --config koch` records an
    episode that `igbt dataset info` reads back."""
    listen = f"tcp/127.0.0.1:{free_tcp_port()}"
    ui_port = free_tcp_port()
    demo = subprocess.Popen(
        [
            str(installed["igbt"]),
            "demo",
            "--rig",
            "koch",
            "--duration",
            "60",
            "--listen",
            listen,
            "--ui-port",
            str(ui_port),
        ],
        cwd=installed["cwd"],
        env=installed["env"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert demo.stdout is not None  # stdout=PIPE
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 90
        status = re.compile(r"follower q=")
        while time.monotonic() < deadline:
            line = demo.stdout.readline()
            if not line:
                break
            lines.append(line)
            if status.search(line):
                break
        assert any(status.search(x) for x in lines), "".join(lines)
        page = urllib.request.urlopen(f"http://127.0.0.1:{ui_port}/", timeout=10).read()
        assert b"<html" in page.lower()
        dataset = installed["cwd"] / "data" / "koch_wheel"
        rec = _run(
            installed,
            "record",
            "--config",
            "koch",
            "--dataset",
            str(dataset),
            "--task",
            "wheel test",
            "--episodes",
            "1",
            "--episode-time",
            "2",
            "--reset-time",
            "0",
            "--no-keyboard",
            "--connect",
            listen,
            timeout=120,
        )
        assert rec.returncode == 0, rec.stdout + rec.stderr
        info = _run(installed, "dataset", "info", "--json", str(dataset))
        assert info.returncode == 0, info.stderr
        summary = json.loads(info.stdout)
        assert summary["episodes"] == 1 and summary["frames"] > 50, info.stdout
    finally:
        demo.terminate()
        try:
            rest, _ = demo.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            demo.kill()
            rest, _ = demo.communicate()
        lines.append(rest or "")
    assert "Traceback" not in "".join(lines), "".join(lines)
    assert "compiled physics core" not in "".join(lines), "the emulators fell back to numpy: " + "".join(lines)
