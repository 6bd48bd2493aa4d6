"""Run a rig for a test: the coordinator and agents as real processes, emulated buses beside them.

The emulated buses ("the hardware") run in threads of the test process through
agents.sim.serve_arm (or, with ``emulator_processes=True``, as `igbt emulate`
subprocesses, which spreads big rigs over the cores), the agents and the
coordinator as `igbt` subprocesses, all over Zenoh on a loopback endpoint. An
observer session reads what they publish.
"""

from __future__ import annotations

import socket
import tempfile
import threading
from pathlib import Path

from agents.config import load_rig
from agents.sim.serve_arm import ServeArmConfig, serve
from agents.zenoh_session import ZenohConfig
from server.launcher import Child, Launcher, set_priority, wait_for
from server.observer import Observer, pairs_engaged


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RigRun:
    def __init__(
        self,
        config_path: str | Path,
        endpoint: str,
        mode: str | None = None,
        *,
        emulator_processes: bool = False,
        engage_timeout_s: float = 20.0,
        emulator_priority: int | None = -5,
    ) -> None:
        self.config_path = str(config_path)
        self.rig = load_rig(config_path)
        self.endpoint = endpoint
        self.mode = mode
        self.emulator_processes = emulator_processes
        self.engage_timeout_s = engage_timeout_s
        self.emulator_priority = emulator_priority
        """With emulator_processes: their nice value (negative = ahead of other work; needs root,
        ignored otherwise). The emulated buses stand for hardware, which never stalls."""
        self.launcher = Launcher(echo=False)
        self._tmp = tempfile.TemporaryDirectory(prefix="igbt-test-")
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.links: dict[str, str] = {}
        self._observer: Observer | None = None

    @property
    def observer(self) -> Observer:
        """The observer session; there is one while the rig runs (inside ``with``)."""
        assert self._observer is not None, "the rig is not running"
        return self._observer

    def start_router(self) -> None:
        self.launcher.start(
            "router",
            "router",
            ["router", "--listen", self.endpoint],
            lambda line: "[router] Zenoh router listening" in line,
        )

    def start_coordinator(self) -> None:
        args = ["coordinator", "--config", self.config_path, "--connect", self.endpoint]
        if self.mode:
            args += ["--mode", self.mode]
        self.launcher.start("coordinator", "coordinator", args, lambda line: "[coordinator] rig" in line)

    def start_emulators(self) -> None:
        if self.emulator_processes:
            for arm in self.rig.arms:
                link = str(Path(self._tmp.name) / f"{arm}.pty")

                def ready(line: str, link: str = link) -> bool:
                    return line.strip() == link

                self.launcher.start(
                    "emulate",
                    f"emu-{arm}",
                    ["emulate", "--config", self.config_path, "--arm", arm, "--link", link, "--connect", self.endpoint],
                    ready,
                )
                self.links[arm] = link
                if self.emulator_priority is not None:
                    set_priority(self.child(f"emu-{arm}").proc.pid, self.emulator_priority)
            return
        for arm in self.rig.arms:
            link = str(Path(self._tmp.name) / f"{arm}.pty")
            up = threading.Event()
            cfg = ServeArmConfig(
                rig=self.rig, arm=arm, link=link, zenoh=ZenohConfig(mode="client", connect=(self.endpoint,))
            )
            t = threading.Thread(target=serve, args=(cfg, self._stop, lambda *_, up=up: up.set()), daemon=True)
            t.start()
            assert up.wait(15), f"emulated bus of {arm} did not come up"
            self._threads.append(t)
            self.links[arm] = link

    def start_agent(self, arm: str) -> None:
        self.launcher.start(
            "agent",
            arm,
            [
                "agent",
                "--config",
                self.config_path,
                "--arm",
                arm,
                "--port",
                self.links[arm],
                "--connect",
                self.endpoint,
            ],
            lambda line: "agent of rig" in line,
        )

    def __enter__(self) -> RigRun:
        try:
            self.start_router()
            self.start_coordinator()
            self.start_emulators()
            for arm in self.rig.arms:
                self.start_agent(arm)
            self._observer = obs = Observer(self.rig, self.endpoint)
            assert wait_for(lambda: pairs_engaged(obs.status), self.engage_timeout_s), (
                f"the pairs never engaged: {obs.status}"
            )
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._observer is not None:
            self._observer.close()
        self.launcher.stop()
        self._stop.set()
        for t in self._threads:
            t.join(10)
        self._tmp.cleanup()

    def child(self, name: str) -> Child:
        return next(c for _, c in self.launcher.children if c.name == name)
