"""Zenoh security on loopback: mutual TLS, the ACL, user/password, and the real rig under mTLS + ACL.

Certificates are made in the test with `igbt certs`' code; the shipped configs/zenoh/*.json5
files are copied next to them (their relative paths then point at the test's certificates).
Routers and clients are real Zenoh sessions over tls/ on 127.0.0.1; the user/password and rig
tests run real `igbt` processes.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import msgspec
import pytest
from rig_runner import free_tcp_port

from agents import messages as wire
from agents.clock_sync import ClockClient, ClockServer
from agents.errors import IgbtError
from agents.rig_clock import RigClock
from agents.zenoh_session import ZenohConfig, open_session
from server.certs_cli import CertsConfig
from server.certs_cli import main as make_certs
from server.launcher import Child, Launcher, igbt_argv, wait_for

pytestmark = pytest.mark.slow  # real processes or long simulations: not in make test-fast

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs" / "zenoh"
RIG = "r"
PASSWORD = "pw-7f3a9c1e-not-for-logs"


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("pki")
    make_certs(
        CertsConfig(
            out=str(d / "certs"),
            clients=("leader", "follower", "coordinator", "ui", "viewer", "intruder", "recorder", "sim", "replay"),
        )
    )
    make_certs(CertsConfig(out=str(d / "other-ca"), ca_name="someone else's CA", clients=("coordinator",)))
    for f in CONFIGS.glob("*.json5"):
        shutil.copy(f, d)
    users = d / "certs" / "users.txt"
    users.write_text(f"coordinator:{PASSWORD}\n")
    users.chmod(0o600)
    return d


def identity(pki: Path, name: str, certs: str = "certs") -> tuple[str, ...]:
    return (
        f'transport/link/tls/connect_certificate:"{pki / certs / name}.pem"',
        f'transport/link/tls/connect_private_key:"{pki / certs / name}.key"',
    )


class Net:
    """A router with one of the shipped configs on a fresh tls/ port, and clients of it."""

    def __init__(self, pki: Path, router_config: str) -> None:
        self.pki = pki
        self.endpoint = f"tls/localhost:{free_tcp_port()}"
        self.router = open_session(
            ZenohConfig(mode="router", listen=(self.endpoint,), config_file=str(pki / router_config))
        )
        self.sessions = [self.router]

    def client(
        self, name: str | None, config: str = "client-mtls.json5", certs: str = "certs", endpoint: str | None = None
    ):
        overrides = identity(self.pki, name, certs) if name else ()
        s = open_session(
            ZenohConfig(
                mode="client",
                connect=(endpoint or self.endpoint,),
                config_file=str(self.pki / config),
                overrides=overrides,
            )
        )
        self.sessions.append(s)
        return s

    def close(self) -> None:
        for s in reversed(self.sessions):
            s.close()


@pytest.fixture
def acl_net(pki):
    net = Net(pki, "router-acl.json5")
    yield net
    net.close()


class Inbox:
    """Payloads received on a key expression, decoded when possible."""

    def __init__(self, session, key: str) -> None:
        self.items: list[bytes] = []
        self._sub = session.declare_subscriber(key, lambda s: self.items.append(s.payload.to_bytes()))


def command(seq: int, goal_rad: float, arm: str = "follower") -> bytes:
    return wire.encode(
        wire.ArmCommand(
            seq=seq,
            stamp_ns=time.time_ns(),
            arm=arm,
            servo="position",
            goal_position_rad=[goal_rad],
            goal_current_a=[1.0],
        )
    )


def control(seq: int, **fields) -> bytes:
    return wire.encode(wire.ControlRequest(seq=seq, stamp_ns=time.time_ns(), **fields))


def state(seq: int, arm: str = "follower") -> bytes:
    return wire.encode(
        wire.ArmState(
            seq=seq,
            stamp_ns=time.time_ns(),
            arm=arm,
            q_rad=[0.0],
            dq_rad_s=[0.0],
            current_a=[0.0],
            hardware_error=[0],
            servo=["position"],
            torque_on=[True],
            goal_position_rad=[0.0],
            goal_current_a=[0.0],
        )
    )


def settle(s: float = 0.6) -> None:
    """Let declarations and samples cross the router (an absence can only be shown by waiting)."""
    time.sleep(s)


def seqs(inbox: Inbox, kind) -> list[int]:
    return [m.seq for m in (wire.WireDecoder(kind).try_decode(p) for p in inbox.items) if m is not None]


# (1) the legitimate path
def test_mtls_acl_lets_the_coordinator_command_the_agent_and_the_ui_control_it(acl_net):
    # Declared publishers first, subscribers after, as the real processes start in any order: the
    # router must be allowed to tell each publisher where its subscribers are.
    coord, agent, ui = acl_net.client("coordinator"), acl_net.client("follower"), acl_net.client("ui")
    cmd_pub = coord.declare_publisher(wire.key(RIG, "follower", "command"))
    state_pub = agent.declare_publisher(wire.key(RIG, "follower", "state"))
    ctl_pub = ui.declare_publisher(wire.key(RIG, "control"))
    settle()
    cmds, ctls = Inbox(agent, wire.key(RIG, "follower", "command")), Inbox(agent, wire.key(RIG, "control"))
    states = Inbox(coord, wire.key(RIG, "*", "state"))
    coord.declare_queryable(wire.key(RIG, "control"), lambda q: q.reply(wire.key(RIG, "control"), b"settings"))
    settle()
    cmd_pub.put(command(1, 0.2))
    ctl_pub.put(control(1, mode="frbt"))
    state_pub.put(state(1))
    assert wait_for(
        lambda: (
            seqs(cmds, wire.ArmCommand) == [1]
            and seqs(ctls, wire.ControlRequest) == [1]
            and seqs(states, wire.ArmState) == [1]
        ),
        5,
    ), (cmds.items, ctls.items, states.items)
    replies = [r.ok.payload.to_bytes() for r in ui.get(wire.key(RIG, "control"), timeout=3.0) if r.ok]
    assert replies == [b"settings"]


def test_every_role_but_the_viewer_may_ask_the_coordinator_s_clock(acl_net):
    """igbt/<rig>/clock (agents/clock_sync.py) under the shipped ACL: arms, UI, recorder, emulated
    buses and replay get the coordinator's reply; the viewer does not."""
    coord = acl_net.client("coordinator")
    server = ClockServer(coord, RIG, clock=RigClock())
    try:
        askers = {n: acl_net.client(n) for n in ("follower", "ui", "recorder", "sim", "replay", "viewer")}
        settle()
        answered = {
            n: any(r.ok is not None for r in s.get(wire.key(RIG, "clock"), timeout=2.0)) for n, s in askers.items()
        }
        assert answered == {n: n != "viewer" for n in askers}, answered
        client = ClockClient(askers["follower"], RIG, clock=RigClock())
        assert client.exchange() is not None and client.clock.synced
    finally:
        server.close()


def test_the_recorder_and_the_emulated_bus_get_what_their_jobs_need_and_no_more(acl_net):
    ui, rec, sim, agent = (acl_net.client(n) for n in ("ui", "recorder", "sim", "follower"))
    pubs = {
        "status": rec.declare_publisher(wire.key(RIG, "recorder", "status")),
        "world": sim.declare_publisher(wire.key(RIG, "follower", "sim", "world")),
        "operator": ui.declare_publisher(wire.key(RIG, "follower", "sim", "operator")),
        "state": agent.declare_publisher(wire.key(RIG, "follower", "state")),
    }
    rec_states, rec_ctl = Inbox(rec, wire.key(RIG, "*", "state")), Inbox(rec, wire.key(RIG, "recorder", "control"))
    ui_rec, ui_world = Inbox(ui, wire.key(RIG, "recorder", "status")), Inbox(ui, wire.key(RIG, "*", "sim", "world"))
    sim_op, agent_cmd = Inbox(sim, wire.key(RIG, "*", "sim", "operator")), Inbox(agent, wire.key(RIG, "*", "command"))
    settle()
    for name, pub in pubs.items():
        pub.put(name.encode())
    ui.put(wire.key(RIG, "recorder", "control"), b"record")
    assert wait_for(
        lambda: (
            rec_states.items == [b"state"]
            and rec_ctl.items == [b"record"]
            and ui_rec.items == [b"status"]
            and ui_world.items == [b"world"]
            and sim_op.items == [b"operator"]
        ),
        5,
    ), (rec_states.items, rec_ctl.items, ui_rec.items, ui_world.items, sim_op.items)
    # Neither may command an arm; the emulated bus may not publish states.
    rec.put(wire.key(RIG, "follower", "command"), command(10**9, 1.0))
    sim.put(wire.key(RIG, "follower", "command"), command(10**9, 1.0))
    sim.put(wire.key(RIG, "leader", "state"), state(10**9, arm="leader"))
    settle()
    assert agent_cmd.items == [] and seqs(rec_states, wire.ArmState) == []


# (1b) each arm's certificate is tied to its own arm's keys (issue 13: the leader's certificate
# could publish the follower's state)
def _forge_as_leader(net: Net, rig: str, other_rig: str | None = None) -> None:
    """The leader's certificate publishes the follower's state and commands (declared publishers
    and plain puts) and declares the follower's and the coordinator's liveliness tokens; only its
    own state and token get through to the coordinator, and it cannot read the follower's commands."""
    coord, follower = net.client("coordinator"), net.client("follower")
    leader, leader_spy = net.client("leader"), net.client("leader")  # the spy: a second session
    states = {arm: Inbox(coord, wire.key(rig, arm, "state")) for arm in ("leader", "follower")}
    wide = Inbox(coord, wire.key(rig, "*", "state"))
    f_cmds = Inbox(follower, wire.key(rig, "follower", "command"))
    spy_cmds = Inbox(leader_spy, wire.key(rig, "follower", "command"))
    alive: list[str] = []
    coord.liveliness().declare_subscriber(
        wire.key(rig, "alive", "**"), lambda s: alive.append(str(s.key_expr)), history=True
    )
    own = leader.declare_publisher(wire.key(rig, "leader", "state"))
    forged_state = leader.declare_publisher(wire.key(rig, "follower", "state"))
    forged_cmd = leader.declare_publisher(wire.key(rig, "follower", "command"))
    cmd_pub = coord.declare_publisher(wire.key(rig, "follower", "command"))
    tokens = [
        leader.liveliness().declare_token(wire.key(rig, "alive", n)) for n in ("leader", "follower", "coordinator")
    ]
    settle()
    evil = 10**9
    forged_state.put(state(evil, arm="follower"))
    leader.put(wire.key(rig, "follower", "state"), state(evil + 1, arm="follower"))
    forged_cmd.put(command(evil + 2, 1.5))
    leader.put(wire.key(rig, "follower", "command"), command(evil + 3, 1.5))
    if other_rig:  # the same arm name in another rig: not this certificate's
        leader.put(wire.key(other_rig, "leader", "state"), state(evil + 4, arm="leader"))
    own.put(state(5, arm="leader"))
    cmd_pub.put(command(6, 0.1))
    assert wait_for(
        lambda: (
            seqs(states["leader"], wire.ArmState) == [5]
            and seqs(f_cmds, wire.ArmCommand) == [6]
            and wire.key(rig, "alive", "leader") in alive
        ),
        5,
    ), (states["leader"].items, f_cmds.items, alive)
    settle()
    assert seqs(states["follower"], wire.ArmState) == [], "the leader's certificate published the follower's state"
    assert seqs(wide, wire.ArmState) == [5], "a forged state reached a wildcard subscriber"
    assert seqs(f_cmds, wire.ArmCommand) == [6], "the leader's certificate commanded the follower"
    assert spy_cmds.items == [], "the leader's certificate read the follower's commands"
    assert alive == [wire.key(rig, "alive", "leader")], f"the leader declared another process's token: {alive}"
    del tokens


def test_an_arm_certificate_publishes_only_its_own_arm_under_the_shipped_acl(acl_net):
    _forge_as_leader(acl_net, RIG)


def test_a_per_rig_acl_from_igbt_certs_ties_each_arm_to_its_own_rig_and_keys(tmp_path):
    """`igbt certs --rig` writes a router config for that rig's arms only: the leader's certificate
    may publish igbt/xm430_pair/leader/state, neither the follower's keys nor another rig's leader."""
    out = tmp_path / "certs"
    make_certs(CertsConfig(out=str(out), rigs=(str(ROOT / "configs" / "xm430_pair.toml"),)))
    shutil.copy(CONFIGS / "client-mtls.json5", tmp_path)
    net = Net.__new__(Net)
    net.pki, net.endpoint = tmp_path, f"tls/localhost:{free_tcp_port()}"
    net.router = open_session(
        ZenohConfig(mode="router", listen=(net.endpoint,), config_file=str(out / "router-acl-xm430_pair.json5"))
    )
    net.sessions = [net.router]
    try:
        _forge_as_leader(net, "xm430_pair", other_rig="koch")
        # The rig's other roles still work, and only on this rig's keys.
        ui, coord = net.client("ui"), net.client("coordinator")
        ctl = Inbox(coord, wire.key("xm430_pair", "control"))
        other = Inbox(coord, wire.key("koch", "control"))
        settle()
        ui.put(wire.key("xm430_pair", "control"), control(1, mode="frbt"))
        ui.put(wire.key("koch", "control"), control(2, mode="frbt"))
        assert wait_for(lambda: seqs(ctl, wire.ControlRequest) == [1], 5)
        settle()
        assert other.items == [], "a per-rig ACL let a control request through on another rig's keys"
    finally:
        net.close()


# (2) no credentials: no session at all; a certificate with an unknown name: nothing gets through
def test_a_client_without_a_lab_certificate_cannot_connect_or_reach_the_agent(acl_net, pki):
    agent = acl_net.client("follower")
    cmds, ctls = Inbox(agent, wire.key(RIG, "follower", "command")), Inbox(agent, wire.key(RIG, "control"))
    port = acl_net.endpoint.rsplit(":", 1)[1]
    with pytest.raises(IgbtError, match="could not open a Zenoh session"):  # plain TCP to the TLS port
        open_session(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",)))
    with pytest.raises(IgbtError, match="could not open a Zenoh session"):  # TLS, no client certificate
        acl_net.client(None, config="client-tls.json5")
    with pytest.raises(IgbtError, match="could not open a Zenoh session"):  # a certificate of another CA
        acl_net.client("coordinator", certs="other-ca")
    # A certificate of the lab CA whose name is in no ACL subject: connected, but denied everything.
    intruder = acl_net.client("intruder")
    spy = Inbox(intruder, wire.key(RIG, "*", "state"))
    settle()
    intruder.put(wire.key(RIG, "follower", "command"), command(10**9, 1.5))
    intruder.put(wire.key(RIG, "control"), control(10**9, stop=True))
    agent.put(wire.key(RIG, "follower", "state"), state(7))
    settle()
    assert cmds.items == [] and ctls.items == [], "an unlisted certificate reached the agent"
    assert spy.items == [], "an unlisted certificate read the states"


# (3) the viewer: reads states and statuses, nothing else
def test_the_viewer_reads_states_but_cannot_command_control_or_read_commands(acl_net):
    agent = acl_net.client("follower")
    cmds, ctls = Inbox(agent, wire.key(RIG, "follower", "command")), Inbox(agent, wire.key(RIG, "control"))
    coord = acl_net.client("coordinator")
    coord.declare_queryable(wire.key(RIG, "control"), lambda q: q.reply(wire.key(RIG, "control"), b"settings"))
    viewer = acl_net.client("viewer")
    v_states = Inbox(viewer, wire.key(RIG, "*", "state"))
    v_status = Inbox(viewer, wire.key(RIG, "coordinator", "status"))
    v_cmds = Inbox(viewer, wire.key(RIG, "*", "command"))
    v_ctls = Inbox(viewer, wire.key(RIG, "control"))
    watcher = acl_net.client("viewer")  # a separate session: its own puts are not delivered locally
    w_all = Inbox(watcher, "igbt/**")  # wider than the ACL allows: refused, not filtered
    settle()
    viewer.put(wire.key(RIG, "follower", "command"), command(10**9, 1.5))
    viewer.put(wire.key(RIG, "control"), control(10**9, mode="spbt", stop=True))
    settle()
    assert cmds.items == [] and ctls.items == [], "the viewer's command or control reached the agent"
    assert [r for r in viewer.get(wire.key(RIG, "control"), timeout=1.0) if r.ok] == [], (
        "the viewer's query was answered"
    )
    v_cmds.items.clear(), v_ctls.items.clear()  # the viewer's own puts, delivered inside its session
    coord.put(wire.key(RIG, "follower", "command"), command(2, 0.1))
    coord.put(wire.key(RIG, "coordinator", "status"), b"status")
    agent.put(wire.key(RIG, "follower", "state"), state(3))
    assert wait_for(lambda: seqs(v_states, wire.ArmState) == [3] and v_status.items == [b"status"], 5), (
        v_states.items,
        v_status.items,
    )
    assert wait_for(lambda: seqs(cmds, wire.ArmCommand) == [2], 5)  # commands flowed meanwhile
    settle()
    assert v_cmds.items == [] and v_ctls.items == [] and w_all.items == [], (
        "the viewer read commands or control, or a subscription wider than the ACL allows"
    )


# (4) user/password over TLS, with real `igbt` processes
def _output(child: Child) -> str:
    child._reader.join(timeout=5)
    return "\n".join(child.lines)


def test_user_password_wrong_refused_right_admitted_never_printed(pki, tmp_path):
    endpoint = f"tls/localhost:{free_tcp_port()}"
    rig_cfg = ROOT / "configs" / "xm430_pair.toml"
    router = Child(
        "router",
        igbt_argv("router", "--zenoh-config", str(pki / "router-usrpwd.json5"), "--listen", endpoint),
        lambda line: "listening" in line,
        echo=False,
    )
    children = [router]
    try:
        router.wait_ready(20)
        coord_args = igbt_argv(
            "coordinator",
            "--config",
            str(rig_cfg),
            "--connect",
            endpoint,
            "--zenoh-config",
            str(pki / "client-usrpwd.json5"),
        )
        wrong = Child(
            "wrong",
            coord_args,
            lambda line: False,
            echo=False,
            env={"IGBT_ZENOH_USER": "coordinator", "IGBT_ZENOH_PASSWORD": PASSWORD[::-1]},
        )
        children.append(wrong)
        assert wrong.proc.wait(30) == 1
        assert "could not open a Zenoh session" in _output(wrong)
        nobody = Child("nobody", coord_args, lambda line: False, echo=False, env={})
        children.append(nobody)
        assert nobody.proc.wait(30) == 1
        pw_file = tmp_path / "pw"
        pw_file.write_text(PASSWORD + "\n")
        right = Child(
            "right",
            coord_args,
            lambda line: "[coordinator] rig" in line,
            echo=False,
            env={"IGBT_ZENOH_USER": "coordinator", "IGBT_ZENOH_PASSWORD_FILE": str(pw_file)},
        )
        children.append(right)
        right.wait_ready(30)
        assert right.proc.poll() is None
        # A password on the command line is refused before anything is opened (it would show in `ps`).
        argv_pw = Child(
            "argv", [*coord_args, "-o", f'transport/auth/usrpwd/password:"{PASSWORD}"'], lambda line: False, echo=False
        )
        children.append(argv_pw)
        assert argv_pw.proc.wait(30) == 1
        assert "IGBT_ZENOH_PASSWORD" in _output(argv_pw)
    finally:
        for c in reversed(children):
            c.stop(timeout_s=5)
    for c in children:
        out = _output(c)
        assert PASSWORD not in out and PASSWORD[::-1] not in out, f"{c.name} printed a password:\n{out}"


# (5) the real rig over mTLS + the ACL, with intruders
class SecureRig:
    """Router (router-acl.json5), coordinator and agents of the XM430 pair as `igbt` processes over mTLS,
    each with its own certificate; the emulated buses as `igbt emulate` processes (no Zenoh side channel)."""

    CONFIG = ROOT / "configs" / "xm430_pair.toml"

    def __init__(self, pki: Path) -> None:
        self.pki = pki
        self.endpoint = f"tls/localhost:{free_tcp_port()}"
        self.launcher = Launcher(echo=False)
        self.client_cfg = ("--connect", self.endpoint, "--zenoh-config", str(pki / "client-mtls.json5"))

    def _as(self, name: str) -> list[str]:
        return [a for o in identity(self.pki, name) for a in ("-o", o)]

    def __enter__(self) -> SecureRig:
        try:
            L, cfg = self.launcher, str(self.CONFIG)
            L.start(
                "router",
                "router",
                ["router", "--zenoh-config", str(self.pki / "router-acl.json5"), "--listen", self.endpoint],
                lambda line: "listening" in line,
            )
            L.start(
                "coordinator",
                "coordinator",
                ["coordinator", "--config", cfg, *self.client_cfg, *self._as("coordinator")],
                lambda line: "[coordinator] rig" in line,
            )
            for arm in ("leader", "follower"):
                link = str(self.pki / f"{arm}-{self.endpoint.rsplit(':', 1)[1]}.pty")

                def ready(line: str, link: str = link) -> bool:
                    return line.strip() == link

                emu = L.start(
                    "emulate", f"emu-{arm}", ["emulate", "--config", cfg, "--arm", arm, "--link", link], ready
                )
                try:  # the emulated buses stand for hardware, which never stalls (as in rig_runner)
                    os.setpriority(os.PRIO_PROCESS, emu.proc.pid, -5)
                except OSError:
                    pass
                L.start(
                    "agent",
                    arm,
                    ["agent", "--config", cfg, "--arm", arm, "--port", link, *self.client_cfg, *self._as(arm)],
                    lambda line: "agent of rig" in line,
                )
        except BaseException:
            self.launcher.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.launcher.stop()

    def tails(self) -> str:
        return "\n".join(f"{c.name}: {c.lines[-3:]}" for _, c in self.launcher.children)


@pytest.mark.slow
@pytest.mark.system  # a whole rig on 2 shared cores: one rerun (tests/conftest.py)
def test_the_rig_keeps_running_over_mtls_while_intruders_try_to_command_and_stop_it(pki):
    rig_name = "xm430_pair"
    with SecureRig(pki) as rig:
        net = Net.__new__(Net)  # clients of the rig's router (no router of its own)
        net.pki, net.endpoint, net.sessions = pki, rig.endpoint, []
        try:
            ui = net.client("ui")
            states: dict[str, list[wire.ArmState]] = {"leader": [], "follower": []}
            status: list[wire.CoordinatorStatus] = []
            dec_s, dec_c = wire.WireDecoder(wire.ArmState), wire.WireDecoder(wire.CoordinatorStatus)

            def on_state(s):
                m = dec_s.try_decode(s.payload.to_bytes())
                if m is not None:
                    states[m.arm].append(m)

            def on_status(s):
                m = dec_c.try_decode(s.payload.to_bytes())
                if m is not None:
                    status.append(m)

            ui.declare_subscriber(wire.key(rig_name, "*", "state"), on_state)
            ui.declare_subscriber(wire.key(rig_name, "coordinator", "status"), on_status)
            assert wait_for(
                lambda: (
                    status
                    and not any(p.gated_off for p in status[-1].pairs)
                    and states["leader"]
                    and states["follower"]
                    and not states["follower"][-1].holding
                ),
                30,
            ), f"the rig never engaged over mTLS: {status[-1:]}\n{rig.tails()}"
            q0 = states["follower"][-1].q_rad[0]

            port = rig.endpoint.rsplit(":", 1)[1]
            with pytest.raises(IgbtError):
                open_session(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",)))
            with pytest.raises(IgbtError):
                net.client(None, config="client-tls.json5")
            intruders = [net.client("viewer"), net.client("intruder")]
            time.sleep(0.5)
            n_at = {arm: len(states[arm]) for arm in states}  # each arm's count when the attack starts
            n_states, n_status = n_at["follower"], len(status)
            evil_seq = 10**9
            for i in range(100):  # 1 s of attacks at 100 Hz
                for s in intruders:
                    for arm in ("leader", "follower"):
                        s.put(wire.key(rig_name, arm, "command"), command(evil_seq + i, q0 + 1.5, arm=arm))
                    s.put(
                        wire.key(rig_name, "control"),
                        control(evil_seq + i, mode="spbt", stop=True, torque={"follower": False, "leader": False}),
                    )
                time.sleep(0.01)
            time.sleep(0.5)
            after_f, after_s = states["follower"][n_states:], status[n_status:]
            assert len(after_f) > 10 and len(after_s) > 5, "the rig stopped publishing during the attack"
            assert all(m.command_seq < evil_seq for arm in states for m in states[arm]), (
                "an agent applied an intruder's command"
            )
            # Under load an agent may briefly hold on its own deadman (timing, not the intruders): what
            # must never happen is the intruders' effect: their stop, mode, torque-off or goal.
            assert all(all(m.torque_on) for arm in states for m in states[arm][n_at[arm] :]), (
                "an intruder turned torque off"
            )
            modes = {arm: states[arm][n_at[arm] - 1].servo for arm in states}
            assert all(m.servo == modes[arm] for arm in states for m in states[arm][n_at[arm] :]), (
                "an arm changed its operating mode during the attack"
            )
            assert not any("stop" in m.hold_reason for arm in states for m in states[arm]), (
                "an agent obeyed an intruder's stop"
            )
            assert all(abs(m.q_rad[0] - q0) < 0.2 for m in after_f), "the follower moved toward the intruder's goal"
            assert all(st.mode == "igbt" and not st.stopped for st in after_s), (
                "the intruders changed the mode or stopped the rig"
            )
            settings = [
                msgspec.msgpack.decode(r.ok.payload.to_bytes(), type=wire.ControlSettings)
                for r in ui.get(wire.key(rig_name, "control"), timeout=3.0)
                if r.ok
            ]
            assert [(c.mode, c.stopped) for c in settings] == [("igbt", False)], settings
            assert wait_for(
                lambda: not any(p.gated_off for p in status[-1].pairs) and not states["follower"][-1].holding, 10
            ), "the pair did not keep teleoperating"
            # The legitimate UI still controls the rig through the same router.
            ui.put(wire.key(rig_name, "control"), control(1, mode="frbt"))
            assert wait_for(lambda: status[-1].mode == "frbt", 5), "the UI's control did not get through"
            ui.put(wire.key(rig_name, "control"), control(2, mode="igbt"))
            assert wait_for(lambda: status[-1].mode == "igbt", 5)
            dead = rig.launcher.dead()
            assert not dead, f"{[c.name for c in dead]} died"
        finally:
            net.close()
