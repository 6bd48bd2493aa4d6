"""What the coordinator knows about the network between the arms, and what it does about it.

From the states it takes, it measures per arm the link's round trip (the arm's clock exchange,
agents/rig_clock.py), the share of states lost on the way and the holds per minute
(server/link_stats.py), and per pair the one-way delay between the two arms: a state crosses
the follower's link to the coordinator and the leader's link from it, so it is half the sum of
the two round trips. With it the coordinator

- shapes an IGBT leader's gate (``coordinator.delay_compensation = "auto"``,
  server/control/delay_shaping.py), which keeps IGBT stable in contact up to 100 ms one-way in
  the stability map (docs/delay.md); below ``delay_compensation_min_ms`` nothing changes;
- warns when the delay leaves the chosen law's safe envelope, and when the commands' way across
  the network (follower read -> leader write: the pair's delay plus a tick) leaves the agents'
  deadman too little room (they would hold on "late commands" all the time), or a state's way to
  the coordinator (one link) leaves ``stale_ms`` too little.

All of it lands in ``CoordinatorStatus`` (``links``, ``delay_ms``, ``warnings``), which the UI's
link panel shows (server/ui/link_panel.py).
"""

from __future__ import annotations

import numpy as np
import zenoh

from agents import link_report
from agents import messages as wire
from agents.config import PairConfig, RigConfig
from server.control.delay_shaping import DelayAwareGate, envelope_verdict, shaping_for
from server.control.laws import ArmIntent, ControlMode
from server.link_stats import LinkStats

DEADMAN_MARGIN = 0.8
"""Warn when the commands' way across the network takes more than this share of the deadman."""


class LinkMonitor:
    """The coordinator's view of the links (call with the coordinator's lock held)."""

    def __init__(self, rig: RigConfig, session: zenoh.Session | None) -> None:
        self.rig = rig
        self.session = session
        self.stats = LinkStats()
        self.rtt_ms: dict[str, float] = {}
        self.sample_link: dict[str, str] = {}
        self.gates: dict[str, DelayAwareGate] = {}
        cfg = rig.coordinator
        self.compensate = cfg.delay_compensation == "auto"
        self.min_delay_ms = cfg.delay_compensation_min_ms
        self._own_paths: tuple[str, str] = ("", "")
        self._own_paths_at_s = -1e9

    def on_state(self, msg: wire.ArmState, now_s: float) -> None:
        """A state the coordinator took (decoded, in order, from the arm's current instance)."""
        self.stats.on_state(msg.arm, msg.instance, msg.seq, msg.holding, now_s)
        self.rtt_ms[msg.arm] = msg.clock_rtt_ns / 1e6 if msg.clock_rtt_ns >= 0 else -1.0
        self.sample_link[msg.arm] = msg.sample_link

    # -- the delay ---------------------------------------------------------------------------
    def one_way_ms(self, pair: PairConfig) -> float:
        """The one-way delay between the pair's arms (0 while unknown or below the threshold)."""
        rtts = [self.rtt_ms.get(pair.leader, -1.0), self.rtt_ms.get(pair.follower, -1.0)]
        if min(rtts) < 0:
            return 0.0
        delay = sum(rtts) / 2.0
        return delay if delay >= self.min_delay_ms else 0.0

    def rate_hz(self, pair: PairConfig) -> float:
        """The pair's high-level rate: the coordinator's fixed rate, else the follower's loop rate
        (each follower state brings a leader command)."""
        return self.rig.coordinator.rate_hz or self.rig.arm(pair.follower).rate_hz

    def shape_leader(self, mode: ControlMode, pair: PairConfig, n_joints: int, limit_a, cmd: ArmIntent) -> ArmIntent:
        """The leader's command with its gate shaped for the measured delay (IGBT, compensation on)."""
        gate = self.gates.get(pair.name)
        if gate is None:
            gate = self.gates[pair.name] = DelayAwareGate(n_joints, np.asarray(limit_a, dtype=np.float64))
        delay = self.one_way_ms(pair)
        if not self.compensate or mode is not ControlMode.IGBT or delay <= 0.0:
            gate.reset()
            return cmd
        return gate.apply(cmd, shaping_for(mode, delay, self.rate_hz(pair)))

    # -- what the status says ------------------------------------------------------------------
    def links(self, now_s: float, clock_offset_ms: dict[str, float]) -> dict[str, wire.LinkStatus]:
        if now_s - self._own_paths_at_s >= 1.0:  # the live links, read once a second
            paths = link_report.paths(self.session) if self.session is not None else ("", "")
            self._own_paths, self._own_paths_at_s = paths, now_s
        samples, requests = self._own_paths
        out = {
            "coordinator": wire.LinkStatus(
                samples=samples,
                requests=requests,
                rtt_ms=0.0,
                clock_offset_ms=clock_offset_ms.get("coordinator", 0.0),
            )
        }
        for arm in self.rig.arms:
            if arm not in self.rtt_ms:
                continue
            out[arm] = wire.LinkStatus(
                samples=self.sample_link.get(arm, ""),
                rtt_ms=self.rtt_ms[arm],
                clock_offset_ms=clock_offset_ms.get(arm, 0.0),
                loss=round(self.stats.loss(arm), 4),
                holds_per_min=round(self.stats.holds_per_min(arm, now_s), 2),
            )
        return out

    def delays_ms(self) -> dict[str, float]:
        return {p.name: round(self.one_way_ms(p), 2) for p in self.rig.pairs}

    def warnings(self, mode: ControlMode) -> list[str]:
        out = []
        for p in self.rig.pairs:
            delay = self.one_way_ms(p)
            if delay <= 0.0:
                continue
            rate = self.rate_hz(p)
            compensated = self.compensate and mode is ControlMode.IGBT
            verdict = envelope_verdict(mode, min(delay, 1000.0), rate, compensated=compensated)
            if not verdict.inside:
                out.append(f"{p.name}: {verdict.message}")
            # A command reaches an arm about one pair delay (the other arm's link to the coordinator,
            # then its own) and one tick after the state it was made of was read.
            way_ms = delay + 1e3 / rate
            for arm in (p.leader, p.follower):
                deadman = self.rig.arm(arm).deadman_ms
                if way_ms > DEADMAN_MARGIN * deadman:
                    out.append(
                        f"{arm}: commands take about {way_ms:.0f} ms across the network and its deadman_ms is "
                        f"{deadman:g}: it will hold on late commands; raise deadman_ms to at least "
                        f"{way_ms / DEADMAN_MARGIN:.0f}"
                    )
            stale = self.rig.coordinator.stale_ms
            for arm in (p.leader, p.follower):
                state_ms = max(self.rtt_ms.get(arm, 0.0), 0.0) / 2.0 + 1e3 / rate  # one link to get here
                if state_ms > DEADMAN_MARGIN * stale:
                    out.append(
                        f"{arm}: states arrive about {state_ms:.0f} ms old and coordinator.stale_ms is {stale:g}: "
                        f"the pair will be gated off; raise stale_ms to at least {state_ms / DEADMAN_MARGIN:.0f}"
                    )
        return out
