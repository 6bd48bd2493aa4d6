"""Fault suite, one process at a time (issue 8, scenarios 10, 11 and 13): `igbt agent` refusing bad
buses at connect, shutting down safely on every signal, and the coordinator's gravity model
misbehaving. Real `igbt agent` processes against emulated buses on ptys (in this process, so their
registers can be read directly), a real `igbt router`, real Zenoh."""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
from fake_agents import FakeAgents
from reliability import Stopwatch, record
from rig_runner import free_tcp_port

from agents import messages as wire
from agents.config import load_rig, shipped_config
from agents.dynamixel.bus import DynamixelBus
from agents.sim.emulator import Emulator, ServoSpec
from agents.sim.from_config import build_emulator
from agents.zenoh_session import ZenohConfig, open_session
from server.coordinator import Coordinator
from server.launcher import Child, igbt_argv, set_priority, wait_for

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
pytestmark = [pytest.mark.slow, pytest.mark.system]


def _config(tmp: Path, **bus) -> Path:
    """xm430_pair with the follower's bus changed (dxl_id, model, baud_rate_bps)."""
    raw = msgspec.toml.decode((CONFIGS / "xm430_pair.toml").read_bytes())
    fb = raw["arms"]["follower"]["bus"]
    if "dxl_id" in bus or "model" in bus:
        fb["joints"] = [{**fb["joints"][0], **{k: bus[k] for k in ("dxl_id", "model") if k in bus}}]
    if "baud_rate_bps" in bus:
        fb["baud_rate_bps"] = bus["baud_rate_bps"]
        fb["probe_other_baud_rates"] = True
    path = tmp / f"rig_{len(list(tmp.glob('rig_*.toml')))}.toml"
    path.write_bytes(msgspec.toml.encode(raw))
    if not (tmp / "urdf").exists():
        (tmp / "urdf").symlink_to(CONFIGS / "urdf")
    return path


def _agent(config: Path, port: str, endpoint: str = "tcp/127.0.0.1:1") -> subprocess.CompletedProcess:
    return subprocess.run(
        igbt_argv("agent", "--config", str(config), "--arm", "follower", "--port", port, "--connect", endpoint),
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_10_bad_buses_are_refused_at_connect_with_an_actionable_message_and_torque_untouched(tmp_path):
    cases = []
    with Emulator([ServoSpec(dxl_id=1, model="XM430-W350")], baud_rate_bps=4_000_000) as emu:
        port = emu.port_path
        # (a /dev/pts path counts as emulated: no calibration needed, so the missing device itself is met)
        cases.append(("missing device", _agent(_config(tmp_path), "/dev/pts/999"), ["/dev/pts/999"]))
        cases.append(("wrong ID", _agent(_config(tmp_path, dxl_id=7), port), ["7", port]))
        cases.append(("wrong model", _agent(_config(tmp_path, model="XM540-W270"), port), ["XM540-W270", "XM430-W350"]))
        cases.append(("wrong baud rate", _agent(_config(tmp_path, baud_rate_bps=57600), port), ["4000000"]))
        holder = DynamixelBus(
            load_rig(_config(tmp_path))
            .arm("follower")
            .bus.__class__(**{**msgspec.structs.asdict(load_rig(_config(tmp_path)).arm("follower").bus), "port": port})
        )
        holder.connect()
        try:
            cases.append(("busy port", _agent(_config(tmp_path), port), [port]))
        finally:
            holder.close(torque_off=True)
        torque = emu.read_register(1, "torque_enable")
    failures = []
    for name, proc, words in cases:
        text = proc.stdout + proc.stderr
        if proc.returncode == 0 or not all(w in text for w in words):
            failures.append(f"{name}: exit {proc.returncode}, expected {words} in: {text[-600:]}")
    assert not failures, "\n".join(failures)
    assert torque == 0, "a refused connect turned the torque on"
    record(
        10,
        "busy port, missing device, wrong ID, wrong model, wrong baud rate",
        "refused at connect with an actionable message (names the port, ID, model, baud), torque untouched",
        f"{len(cases)} of {len(cases)} refused, each naming what was wrong; torque stayed off",
        True,
    )


@pytest.fixture
def router():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    child = Child(
        "router",
        igbt_argv("router", "--listen", endpoint),
        lambda line: "[router] Zenoh router listening" in line,
        echo=False,
    )
    child.wait_ready(30)
    yield endpoint
    child.stop()


def _start_agent(arm: str, port: str, endpoint: str) -> Child:
    child = Child(
        arm,
        igbt_argv(
            "agent", "--config", str(shipped_config("xm430_pair")), "--arm", arm, "--port", port, "--connect", endpoint
        ),
        lambda line: "agent of rig" in line,
        echo=False,
    )
    child.wait_ready(30)
    time.sleep(0.5)
    return child


def _emulate(arm: str, tmp: Path) -> tuple[Child, str]:
    link = str(tmp / f"{arm}.pty")
    child = Child(
        f"emu-{arm}",
        igbt_argv("emulate", "--config", str(shipped_config("xm430_pair")), "--arm", arm, "--link", link),
        lambda line: line.strip() == link,
        echo=False,
    )
    child.wait_ready(30)
    set_priority(child.proc.pid, -5)  # the emulated bus stands for hardware, never starved (root)
    return child, link


def _registers(rig, arm: str, port: str) -> dict[str, int]:
    """torque_enable, goal and present position of the arm's servo, read through the SDK."""
    bus = DynamixelBus(msgspec.structs.replace(rig.arm(arm).bus, port=port, torque_off_on_close=False))
    bus.connect()
    try:
        return {n: bus._read_reg(0, n) for n in ("torque_enable", "goal_position", "present_position")}
    finally:
        bus.close(torque_off=False)


def test_11_every_way_of_stopping_an_agent_leaves_the_arm_safe(router, tmp_path):
    rig = load_rig(shipped_config("xm430_pair"))
    results = {}
    for k, how in enumerate(("SIGINT", "SIGTERM", "SIGINT twice")):
        d = tmp_path / str(k)
        d.mkdir()
        emus = {a: _emulate(a, d) for a in ("leader", "follower")}
        try:
            kids = {a: _start_agent(a, emus[a][1], router) for a in emus}
            sw = Stopwatch().start()
            for child in kids.values():
                child.signal(signal.SIGINT if how.startswith("SIGINT") else signal.SIGTERM)
                if how == "SIGINT twice":
                    time.sleep(0.01)
                    child.signal(signal.SIGINT)
            codes = {a: c.proc.wait(15) for a, c in kids.items()}
            ms = (time.monotonic() - sw.t0) * 1e3
            out = {a: "\n".join(c.lines) for a, c in kids.items()}
            assert codes == {"leader": 0, "follower": 0}, (how, codes, out)
            assert "holding its present position with torque on" in out["follower"], out["follower"][-800:]
            assert "torque off" in out["leader"], out["leader"][-800:]
            # A second Ctrl+C either finds the teardown running ("already shutting down") or comes
            # after it (ignored): never a traceback or a death by signal (the exit codes above).
            assert "Traceback" not in out["follower"] + out["leader"], out
            # The arms as the agents left them: the follower holds where it is, the leader is free.
            f, lead = _registers(rig, "follower", emus["follower"][1]), _registers(rig, "leader", emus["leader"][1])
            assert f["torque_enable"] == 1 and lead["torque_enable"] == 0, (f, lead)
            assert abs(f["goal_position"] - f["present_position"]) < 20, f
            results[how] = ms
        finally:
            for child, _ in emus.values():
                child.stop()
    # An exception after arming (a bug in a tick): the agent's shutdown still leaves the arm safe.
    from agents.agent import Agent

    emu = build_emulator(rig, "follower").start()
    session = open_session(ZenohConfig(mode="client", connect=(router,)))
    try:
        bus = DynamixelBus(msgspec.structs.replace(rig.arm("follower").bus, port=emu.port_path))
        bus.connect()
        agent = Agent(rig, "follower", session, bus)
        agent.arm_motors()
        ticks = [0]
        real_tick = agent.tick

        def buggy_tick():
            ticks[0] += 1
            if ticks[0] > 20:
                raise RuntimeError("a bug in the loop")
            real_tick()

        agent.tick = buggy_tick
        stop = threading.Event()
        loop = threading.Thread(target=agent.run, args=(stop,), daemon=True)
        loop.start()
        try:  # the bug latches a fault: the process lives on, holding, until it is stopped
            assert wait_for(lambda: agent.fault.startswith("internal error: RuntimeError: a bug in the loop"), 10)
            assert loop.is_alive() and agent.last_goals.holding
        finally:
            stop.set()
            loop.join(10)
            summary = agent.shutdown()
        assert "holding its present position" in summary
        assert emu.read_register(1, "torque_enable") == 1
        assert agent.shutdown() == "already shut down"  # idempotent
    finally:
        session.close()
        emu.stop()
    record(
        11,
        "Ctrl+C, SIGTERM, an exception in the loop after arming, a second Ctrl+C during teardown",
        "shutdown completes (idempotent) and leaves the arms safe: the follower holding with torque on, "
        "the leader torque off",
        ", ".join(f"{k}: both agents out in {v:.0f} ms" for k, v in results.items())
        + "; exception: a latched fault, the follower held, then shutdown held it",
        True,
        **{k.replace(" ", "_"): v for k, v in results.items()},
    )


@pytest.mark.parametrize("misbehaviour", ["raises", "NaN", "absurd"])
def test_13_a_misbehaving_gravity_model_falls_back_to_zero_and_keeps_the_arms_safe(misbehaviour):
    rig = load_rig(shipped_config("openmanipulator_x"))
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    alive = [session.liveliness().declare_token(wire.key(rig.name, "alive", a)) for a in rig.arms]
    commands: dict[str, wire.ArmCommand] = {}
    dec = wire.WireDecoder(wire.ArmCommand)

    def on_command(sample):
        m = dec.try_decode(sample.payload.to_bytes())
        if m is not None:
            commands[m.arm] = m

    sub = session.declare_subscriber(wire.key(rig.name, "*", "command"), on_command)
    coord = Coordinator(rig, session).start()
    pub = FakeAgents(session, rig)
    try:
        pr = coord.pairs[0]
        assert pr.gravity is not None, "openmanipulator_x runs gravity feedforward"
        n = pr.n
        bad = {
            "raises": lambda q: (_ for _ in ()).throw(RuntimeError("pinocchio blew up")),
            "NaN": lambda q: np.full(n, np.nan),
            "absurd": lambda q: np.full(n, 1e6),
        }[misbehaviour]
        pr.gravity.torque_n_m = bad
        sw = Stopwatch().start()
        fell_back = sw.until(lambda: pr.gravity.faults > 0 and "follower" in commands and "leader" in commands, 5)
        assert fell_back is not None, "the gravity model was never used"
        time.sleep(0.2)
        f, lead = commands["follower"], commands["leader"]
        assert np.all(np.asarray(pr.feedforward_a) == 0.0), pr.feedforward_a
        assert np.all(np.isfinite(f.goal_current_a)) and np.all(np.isfinite(lead.goal_current_a))
        assert np.all(np.asarray(lead.goal_current_a) <= pr.leader_limit_a + 1e-9), "the leader's gate is not bounded"
        assert pr.gravity.last_fault, "the fallback was not reported"
    finally:
        pub.close()
        coord.close()
        sub.undeclare()
        for t in alive:
            t.undeclare()
        session.close()
    record(
        13,
        f"the gravity model misbehaving: {misbehaviour}",
        "feedforward bounded, falls back to zero and says why (CoordinatorStatus.faults); commands stay finite "
        "and within the limits",
        f"fell back at once ({fell_back:.0f} ms): {pr.gravity.last_fault[:60]}",
        True,
    )


def test_absurd_but_finite_states_gate_the_pair_off_instead_of_breaking_the_coordinator():
    """A state with q = 1e306 passes the wire checks (finite) but overflows the law: the coordinator
    holds the pair, counts it and keeps running (found by fuzzing the coordinator's inputs)."""
    rig = load_rig(shipped_config("xm430_pair"))
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    alive = [session.liveliness().declare_token(wire.key(rig.name, "alive", a)) for a in rig.arms]
    coord = Coordinator(rig, session).start()
    try:
        pr = coord.pairs[0]
        pr.beta[:] = 1e-3  # the smallest beta the wire accepts
        for seq in range(1, 40):
            for arm in rig.arms:
                q = 1e306 if arm == "follower" else 0.0
                session.put(
                    wire.key(rig.name, arm, "state"),
                    wire.encode(
                        wire.ArmState(
                            seq=seq,
                            stamp_ns=time.time_ns(),
                            arm=arm,
                            q_rad=[q],
                            dq_rad_s=[0.0],
                            current_a=[0.0],
                            hardware_error=[0],
                            servo=["position"],
                            torque_on=[True],
                            goal_position_rad=[q],
                            goal_current_a=[0.0],
                        )
                    ),
                )
            time.sleep(0.005)
        time.sleep(0.2)
        st = coord.status()
        # Since issue 13 the decoder bounds angles (|q| <= 1e6 rad): the absurd state never reaches the
        # law. The law's own fallback for what still overflows is fuzzed in tests/test_fuzz_wire.py.
        assert st.pairs[0].gated_off and st.pairs[0].reason == "no state from follower yet", st.pairs[0]
        assert coord.counts["ArmState.invalid"] >= 30, coord.counts
    finally:
        coord.close()
        for t in alive:
            t.undeclare()
        session.close()
