"""Roll a scripted policy out on a running rig: the follower moves through the agents' safety.

The rig runs as for teleoperation (`igbt demo`, or router, coordinator and agents). This command
switches one pair to the ``policy`` source (``ControlRequest.source``), calls the policy at
``--rate-hz`` with the follower's newest state and sends each target as a ``PolicyAction``. The
coordinator interpolates between the targets at its own rate (no steps), guards the start pose,
holds the follower when no action came for 0.25 s (the policy deadman) and lets the leader mirror
the follower with a low current limit. At the end (the policy returned None, ``--duration-s``,
Ctrl+C) the pair goes back to teleoperation, its follower ramping to the leader (``--keep-policy``:
stay in policy source; the follower then holds by the deadman).

The policy is a Python callable ``policy(obs) -> targets | None``, given as ``module:function``
(importable from the working directory) or a file, ``path/to/file.py`` (its function ``policy``) or
``path/to/file.py:function``. ``obs`` is a :class:`PolicyObservation`; the targets are the
follower's joint positions in rad (a sequence of floats, one per joint), clamped to its joint
limits before they are sent. A LeRobot checkpoint is not taken here: run one with lerobot-record's
``--policy.path`` on the plugin's ``igbt_follower`` with ``drive=policy`` (docs/lerobot.md).

Takeover (issue 19 part 3): the operator moves the leader against the policy (its current above
the coordinator's threshold, ``--takeover-current-a``) or, with ``--keys``, types ``t`` and Enter:
the pair goes to teleop without a jump and is marked as an intervention; the policy goes on being
called (its actions are kept beside the executed ones, ``--csv``) but drives nothing. ``p`` and
Enter hands back to the policy, through the start-pose guard.

``--episode DATASET[:N]`` instead replays a recorded episode as the policy (server/rollout_episode.py).

Examples:
  igbt rollout --config xm430_pair --policy examples/sine.py --rate-hz 30 --duration-s 10
  igbt rollout --config xm430_pair --episode ~/datasets/pick:3 --keys
  igbt rollout --config koch --policy mypkg.policies:reach --pair pair --csv rollout.csv
"""

from __future__ import annotations

import argparse
import csv
import importlib
import importlib.util
import json
import logging
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh

from agents import cli_types, clock_sync, delivery, rig_clock, zenoh_options
from agents import messages as wire
from agents.config import RigConfig, load_rig
from agents.errors import IgbtError
from agents.rate import RateLimiter
from agents.receiver import LatestReceiver
from agents.signals import install_stop_handlers, restore_handlers
from agents.zenoh_session import open_session

logger = logging.getLogger(__name__)


class RolloutError(IgbtError):
    """The rollout cannot start or go on (no rig, a bad policy)."""


@dataclass(frozen=True)
class PolicyObservation:
    """What a scripted policy is called with, once per policy period."""

    t_s: float
    """Seconds since the rollout's first call (0.0 at the first)."""
    step: int
    """Calls so far (0 at the first)."""
    q_rad: np.ndarray
    """The follower's joint positions (its newest state)."""
    dq_rad_s: np.ndarray
    current_a: np.ndarray
    start_q_rad: np.ndarray
    """The follower's positions at the first call."""
    joint_names: tuple[str, ...]
    rate_hz: float


Policy = Callable[[PolicyObservation], Sequence[float] | np.ndarray | None]


class RolloutConfig(msgspec.Struct, frozen=True, kw_only=True):
    config: str
    policy: str = ""
    """module:function or a file (see the module's docstring); or else ..."""
    episode: str = ""
    """... ``DATASET[:N]``: replay episode N's recorded follower goals (server/rollout_episode.py)."""
    pair: str | None = None
    rate_hz: float = 30.0
    duration_s: float = 0.0
    """0: until the policy returns None or Ctrl+C."""
    keep_policy: bool = False
    csv: str | None = None
    keys: bool = False
    """Read ``t`` (take over) and ``p`` (hand back to the policy) lines from stdin."""
    takeover_current_a: float | None = None
    """The leader current that means a takeover (A, every joint; 0: off); None: the coordinator's."""
    connect_timeout_s: float = 15.0
    zenoh: zenoh_options.ZenohFlags = zenoh_options.ZenohFlags()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", required=True, metavar="RIG.toml", type=cli_types.rig_config, help="the running rig's config"
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument(
        "--policy",
        metavar="SPEC",
        help="the policy callable: module:function, path/to/file.py (its `policy`) or path/to/file.py:function",
    )
    which.add_argument(
        "--episode",
        metavar="DATASET[:N]",
        help="a scripted policy that replays episode N (default 0) of a recorded dataset: the follower's "
        "recorded goals in time; the rollout ends with the episode",
    )
    p.add_argument(
        "--pair", metavar="NAME", help="the pair whose follower the policy drives (default: the rig's only pair)"
    )
    p.add_argument("--rate-hz", type=cli_types.float_range(1.0, 1000.0), default=30.0, help="policy rate (default 30)")
    p.add_argument(
        "--duration-s",
        type=cli_types.non_negative_float,
        default=0.0,
        help="stop after this long (default 0: until the policy returns None or Ctrl+C)",
    )
    p.add_argument(
        "--keep-policy",
        action="store_true",
        help="at the end leave the pair in policy source (its follower holds) instead of handing back to teleop",
    )
    p.add_argument(
        "--csv",
        metavar="PATH",
        help="write each action: t_s, stamp_ns (rig time), the targets sent, the follower's positions then",
    )
    p.add_argument(
        "--keys",
        action="store_true",
        help="read lines from stdin: 't' takes over (teleop, an intervention), 'p' hands back to the policy",
    )
    p.add_argument(
        "--takeover-current-a",
        type=cli_types.non_negative_float,
        metavar="A",
        help="a leader current above this (A, per joint, for 0.1 s) takes over from the policy (0: off; "
        "default: the coordinator's, 90%% of the mirror's commanded limit)",
    )
    p.add_argument(
        "--connect-timeout-s",
        type=cli_types.positive_float,
        default=15.0,
        help="wait this long for the rig's follower and coordinator (default 15)",
    )
    zenoh_options.add_arguments(
        p,
        listen=False,
        connect_help="Zenoh endpoint of the rig, e.g. tcp/127.0.0.1:7447 (default: the rig's [zenoh])",
        config_help="a Zenoh JSON5 config file (TLS, ACL)",
    )


def run(args: argparse.Namespace) -> int:
    return main(
        RolloutConfig(
            config=args.config,
            policy=args.policy or "",
            episode=args.episode or "",
            pair=args.pair,
            rate_hz=args.rate_hz,
            duration_s=args.duration_s,
            keep_policy=args.keep_policy,
            csv=args.csv,
            keys=args.keys,
            takeover_current_a=args.takeover_current_a,
            connect_timeout_s=args.connect_timeout_s,
            zenoh=zenoh_options.from_args(args),
        )
    )


def load_policy(spec: str) -> Policy:
    """The callable ``spec`` names: ``module:function``, ``file.py`` (``policy``) or ``file.py:function``."""
    path_part, _, func = spec.rpartition(":") if spec.count(":") and not spec.endswith(".py") else (spec, "", "")
    if not path_part:  # "module" alone is not a spec
        raise RolloutError(f"--policy {spec!r}: give module:function, path/to/file.py or path/to/file.py:function")
    if path_part.endswith(".py") or Path(path_part).is_file():
        path = Path(path_part)
        if not path.is_file():
            raise RolloutError(f"--policy {spec!r}: no file {path}")
        mod_spec = importlib.util.spec_from_file_location(f"igbt_policy_{path.stem}", path)
        if mod_spec is None or mod_spec.loader is None:
            raise RolloutError(f"--policy {spec!r}: {path} is not a Python file")
        module = importlib.util.module_from_spec(mod_spec)
        mod_spec.loader.exec_module(module)
        func = func or "policy"
    else:
        if not func:
            raise RolloutError(f"--policy {spec!r}: give module:function")
        if "" not in sys.path:
            sys.path.insert(0, "")  # the working directory, as `python -m` does
        try:
            module = importlib.import_module(path_part)
        except ImportError as exc:
            raise RolloutError(f"--policy {spec!r}: cannot import {path_part}: {exc}") from None
    fn = getattr(module, func, None)
    if not callable(fn):
        raise RolloutError(f"--policy {spec!r}: {module.__name__} has no callable {func!r}")
    return fn


def pair_of(rig: RigConfig, name: str | None):
    if name is None:
        if len(rig.pairs) != 1:
            names = ", ".join(p.name for p in rig.pairs)
            raise RolloutError(f"rig {rig.name} has {len(rig.pairs)} pairs ({names}): choose one with --pair")
        return rig.pairs[0]
    for p in rig.pairs:
        if p.name == name:
            return p
    raise RolloutError(f"rig {rig.name} has no pair {name!r}; its pairs are {', '.join(p.name for p in rig.pairs)}")


class RigLink:
    """The follower's newest state and the coordinator's status, a control and a policy publisher."""

    def __init__(self, rig: RigConfig, session: zenoh.Session, follower: str) -> None:
        self.rig = rig
        self.session = session
        self.follower = follower
        self.counts: Counter = Counter()
        self._lock = threading.Lock()
        self.state = LatestReceiver(wire.ArmState, follower, rig.arm(follower).n_joints, self.counts)
        self._status_dec = wire.WireDecoder(wire.CoordinatorStatus, None, self.counts)
        self.status: wire.CoordinatorStatus | None = None
        self.instance = wire.new_instance()
        self._seq = 0
        self._policy_pub = delivery.sample_publisher(session, wire.key(rig.name, follower, "policy"))
        self._control_pub = delivery.request_publisher(session, wire.key(rig.name, "control"))
        self._subs = [
            session.declare_subscriber(wire.key(rig.name, follower, "state"), self._on_state),
            session.declare_subscriber(wire.key(rig.name, "coordinator", "status"), self._on_status),
        ]

    def _on_state(self, sample: zenoh.Sample) -> None:
        msg = self.state.decode(sample.payload.to_bytes())
        with self._lock:
            self.state.take(msg)

    def _on_status(self, sample: zenoh.Sample) -> None:
        msg = self._status_dec.try_decode(sample.payload.to_bytes())
        if msg is not None and msg.rig == self.rig.name:
            with self._lock:
                self.status = msg

    def newest(self) -> tuple[wire.ArmState | None, float]:
        with self._lock:
            return self.state.msg, self.state.t_rx

    def pair_status(self, pair: str) -> wire.PairStatus | None:
        with self._lock:
            status = self.status
        return next((p for p in status.pairs if p.name == pair), None) if status is not None else None

    def _next(self) -> int:
        self._seq += 1
        return self._seq

    def control(self, **fields: Any) -> None:
        self._control_pub.put(
            wire.encode(
                wire.ControlRequest(seq=self._next(), stamp_ns=rig_clock.now_ns(), instance=self.instance, **fields)
            )
        )

    def act(self, target: list[float], rate_hz: float) -> int:
        """Publish one target; its ``stamp_ns``."""
        stamp = rig_clock.now_ns()
        self._policy_pub.put(
            wire.encode(
                wire.PolicyAction(
                    seq=self._next(),
                    stamp_ns=stamp,
                    instance=self.instance,
                    arm=self.follower,
                    goal_position_rad=target,
                    rate_hz=rate_hz,
                )
            )
        )
        return stamp

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def _wait(cond: Callable[[], bool], timeout_s: float, stop: threading.Event) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if stop.is_set() or time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@dataclass
class RolloutResult:
    actions: int = 0
    duration_s: float = 0.0
    ended: str = ""
    handed_back: bool = False
    takeovers: int = 0
    handbacks: int = 0
    intervention_actions: int = 0
    """Actions computed while the operator had taken over (kept, not driven)."""


def _read_keys(link: RigLink, pair: str, stop: threading.Event) -> None:
    """``t``: take over; ``p``: hand back to the policy (one per line on stdin)."""
    for line in sys.stdin:
        if stop.is_set():
            return
        word = line.strip().lower()
        if word in ("t", "takeover"):
            link.control(pair=pair, takeover=True)
        elif word in ("p", "policy", "h", "handback"):
            link.control(pair=pair, source="policy")


def rollout(
    cfg: RolloutConfig, rig: RigConfig, policy: Policy, session: zenoh.Session, stop: threading.Event
) -> RolloutResult:
    """Switch the pair to policy source, run the policy, hand back (unless ``keep_policy``)."""
    pair = pair_of(rig, cfg.pair)
    arm = rig.arm(pair.follower)
    lo = np.array([j.min_rad for j in arm.bus.joints])
    hi = np.array([j.max_rad for j in arm.bus.joints])
    link = RigLink(rig, session, pair.follower)
    res = RolloutResult()
    writer = None
    csv_file = open(cfg.csv, "w", newline="") if cfg.csv else None  # noqa: SIM115 - closed in finally
    try:
        if csv_file is not None:
            writer = csv.writer(csv_file)
            names = arm.joint_names
            writer.writerow(
                [
                    "t_s",
                    "stamp_ns",
                    "intervention",
                    *[f"target_{n}" for n in names],
                    *[f"q_{n}" for n in names],
                    *[f"executed_{n}" for n in names],
                ]
            )
        if not _wait(
            lambda: link.newest()[0] is not None and link.pair_status(pair.name) is not None,
            cfg.connect_timeout_s,
            stop,
        ):
            raise RolloutError(
                f"no state from {pair.follower} or no status from the coordinator of rig {rig.name} within "
                f"{cfg.connect_timeout_s:g} s: is the rig running (`igbt demo --rig {rig.name}`)?"
            )
        if cfg.takeover_current_a is not None:
            link.control(pair=pair.name, takeover_current_a=[cfg.takeover_current_a] * arm.n_joints)
        link.control(pair=pair.name, source="policy")
        if not _wait(lambda: getattr(link.pair_status(pair.name), "source", "") == "policy", 5.0, stop):
            raise RolloutError(f"the coordinator did not switch pair {pair.name} to the policy source within 5 s")
        logger.info(
            "pair %s in policy source: %s at %g Hz", pair.name, cfg.policy or f"episode {cfg.episode}", cfg.rate_hz
        )
        if cfg.keys:
            threading.Thread(target=_read_keys, args=(link, pair.name, stop), daemon=True, name="keys").start()
            logger.info("keys: 't' + Enter takes over, 'p' + Enter hands back to the policy")
        intervening = False
        rate = RateLimiter(cfg.rate_hz)
        t0 = time.monotonic()
        start_q: np.ndarray | None = None
        step = 0
        while not stop.is_set():
            t = time.monotonic() - t0
            if cfg.duration_s and t >= cfg.duration_s:
                res.ended = "duration"
                break
            st, t_rx = link.newest()
            if st is None or time.monotonic() - t_rx > 1.0:
                raise RolloutError(f"the follower {pair.follower}'s state is gone (its agent or the link is down)")
            q = np.array(st.q_rad)
            start_q = q if start_q is None else start_q
            obs = PolicyObservation(
                t, step, q, np.array(st.dq_rad_s), np.array(st.current_a), start_q, tuple(arm.joint_names), cfg.rate_hz
            )
            out = policy(obs)
            if out is None:
                res.ended = "the policy returned None"
                break
            target = np.asarray(out, dtype=float).reshape(-1)
            if target.shape != (arm.n_joints,) or not np.all(np.isfinite(target)):
                raise RolloutError(f"the policy returned {out!r}: {arm.n_joints} finite joint positions (rad) expected")
            sent = np.clip(target, lo, hi).tolist()
            stamp = link.act(sent, cfg.rate_hz)
            res.actions += 1
            step += 1
            ps = link.pair_status(pair.name)
            now_intervening = bool(ps is not None and ps.intervention)
            if now_intervening != intervening:
                if now_intervening:
                    res.takeovers += 1
                    logger.info("takeover: %s", ps.takeover if ps is not None else "")
                elif ps is not None and ps.source == "policy":
                    res.handbacks += 1
                    logger.info("handed back to the policy")
                intervening = now_intervening
            if intervening:
                res.intervention_actions += 1
            elif ps is not None and ps.source != "policy":  # switched away by someone else (the UI, a script)
                res.ended = f"pair {pair.name} was switched to {ps.source}"
                break
            if writer is not None:
                writer.writerow(
                    [
                        f"{t:.6f}",
                        stamp,
                        int(intervening),
                        *[f"{v:.6f}" for v in sent],
                        *[f"{v:.6f}" for v in q],
                        *[f"{v:.6f}" for v in st.goal_position_rad],
                    ]
                )
            rate.sleep(stop)
        else:
            res.ended = "stopped"
        res.duration_s = time.monotonic() - t0
    finally:
        try:
            if not cfg.keep_policy:
                link.control(pair=pair.name, source="teleop")
                res.handed_back = _wait(
                    lambda: getattr(link.pair_status(pair.name), "source", "") == "teleop", 3.0, threading.Event()
                )
        finally:
            link.close()
            if csv_file is not None:
                csv_file.close()
    return res


def main(cfg: RolloutConfig, stop: threading.Event | None = None) -> int:
    stop = stop or threading.Event()
    rig = load_rig(cfg.config)
    pair = pair_of(rig, cfg.pair)  # a wrong --pair fails before any connection
    if cfg.episode:
        from server.rollout_episode import episode_policy  # pyarrow and av: 1.2 s, only for an episode

        policy: Policy = episode_policy(cfg.episode, rig, pair)
    else:
        policy = load_policy(cfg.policy)
    previous = install_stop_handlers(stop)
    session = clock = None
    try:
        session = open_session(zenoh_options.session_config(rig.zenoh, cfg.zenoh))
        clock = clock_sync.ClockClient(session, rig.name).start()  # stamps in the coordinator's clock
        res = rollout(cfg, rig, policy, session, stop)
        logger.info(
            "rollout ended (%s): %d actions in %.1f s; %s",
            res.ended,
            res.actions,
            res.duration_s,
            "handed back to teleop" if res.handed_back else "left in policy source (the follower holds)",
        )
        print(
            json.dumps(
                {
                    "takeovers": res.takeovers,
                    "handbacks": res.handbacks,
                    "intervention_actions": res.intervention_actions,
                    "actions": res.actions,
                    "duration_s": round(res.duration_s, 3),
                    "ended": res.ended,
                    "handed_back": res.handed_back,
                }
            ),
            flush=True,
        )
        return 0
    finally:
        if clock is not None:
            clock.close()
        if session is not None:
            session.close()
        restore_handlers(previous)
