"""The Zenoh router's access control list (ACL) for mutual TLS, written from the rigs it serves.

Every process holds a certificate whose common name (CN) is its identity (``igbt certs``). The
ACL ties each identity to the keys of its job. An arm's agent (CN = the arm's name) may only:

- publish its own state, ``igbt/<rig>/<arm>/state``;
- declare its own liveliness token, ``igbt/<rig>/alive/<arm>``;
- subscribe to its own commands, ``igbt/<rig>/<arm>/command``, and to ``igbt/<rig>/control``;
- ask the coordinator's clock, ``igbt/<rig>/clock`` (agents/clock_sync.py; so may every role but
  the viewer).

So the leader's certificate cannot publish the follower's state or commands, nor pretend to be
another process's token. Commands come only from the coordinator (and from ``igbt replay
--drive``'s ``replay`` identity); the other roles are as in docs/security.md.

The rules are written per (rig, arm), because a Zenoh 1.x ACL has no placeholder for "the
subject's own name" in a key expression. ``configs/zenoh/router-acl.json5`` is this module's
output for any rig name (``*``) and the arm names of the shipped rigs; ``igbt certs --rig
CONFIG`` writes one for the given rigs' names and arms (docs/security.md). A test checks that
the shipped file is what :func:`router_acl_json5` writes.

How Zenoh applies the rules (eclipse-zenoh 1.x; flows are seen from the router: ``ingress`` is a
message from that client, ``egress`` one the router sends to it): publishing needs an ingress
``put``; reading needs an ingress ``declare_subscriber`` and an egress ``put``; a declared
publisher also needs an egress ``declare_subscriber`` on what it publishes (the router tells it
where its subscribers are; without it nothing is sent); a rule's key expression must *include*
a subscription's, else the subscription is refused.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence

from agents.errors import ConfigError

ROLES = ("coordinator", "ui", "recorder", "sim", "viewer", "replay")
"""Identities that are not arms (their CNs); an arm may not take one of these names."""
SHIPPED_ARMS = ("leader", "follower", "left_leader", "left_follower", "right_leader", "right_follower")
"""The arm names of configs/*.toml, the subjects of the shipped router-acl.json5."""


def _rule(rid: str, flows: Sequence[str], messages: Sequence[str], keys: Sequence[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": list(flows), "messages": list(messages), "key_exprs": list(keys)}


def access_control(rigs: Mapping[str, Sequence[str]]) -> dict:
    """The ``access_control`` table for ``{rig name: arm names}`` (``"*"``: any rig name)."""
    if not rigs:
        raise ConfigError("an ACL needs at least one rig (igbt certs --rig configs/RIG.toml)")
    arms: dict[str, list[str]] = {}  # arm (CN) -> the rigs it is an arm of
    for rig, names in rigs.items():
        if not rig or any(c in rig for c in "/$?# ") or ("*" in rig and rig != "*"):
            raise ConfigError(f"rig name {rig!r} cannot be part of a key expression")
        for arm in names:
            if arm in ROLES:
                raise ConfigError(
                    f"rig {rig!r}: arm {arm!r} has the name of the {arm!r} role; its agent "
                    "could not have a certificate of its own: rename the arm"
                )
            if not arm or any(c in arm for c in "/*$?# "):
                raise ConfigError(f"rig {rig!r}: arm name {arm!r} cannot be part of a key expression")
            arms.setdefault(arm, []).append(rig)
    r = [f"igbt/{rig}" for rig in rigs]

    def k(*tails: str) -> list[str]:
        return [f"{p}/{t}" for t in tails for p in r]

    rules = [
        # --- the coordinator: commands out, states in, answers the control queries ---
        _rule("coordinator-publish", ["ingress"], ["put"], k("*/command", "coordinator/status")),
        _rule("coordinator-publish-match", ["egress"], ["declare_subscriber"], k("*/command", "coordinator/status")),
        _rule("coordinator-read", ["ingress"], ["declare_subscriber"], k("*/state", "control")),
        _rule("coordinator-read-deliver", ["egress"], ["put"], k("*/state", "control")),
        _rule("coordinator-answer", ["ingress"], ["declare_queryable", "reply"], k("control", "clock")),
        _rule("coordinator-answer-query", ["egress"], ["query"], k("control", "clock")),
        _rule("coordinator-alive", ["ingress"], ["liveliness_token"], k("alive/coordinator")),
        # --- the UI: live control, the emulated operator; reads everything ---
        _rule("ui-publish", ["ingress"], ["put"], k("control", "recorder/control", "*/sim/operator")),
        _rule(
            "ui-publish-match",
            ["egress"],
            ["declare_subscriber", "declare_queryable"],
            k("control", "recorder/control", "*/sim/operator"),
        ),
        _rule("ui-ask", ["ingress"], ["query"], k("control")),
        _rule("ui-ask-reply", ["egress"], ["reply"], k("control")),
        _rule("ui-alive", ["ingress"], ["liveliness_token"], k("alive/ui")),
        # --- the recorder ---
        _rule("recorder-publish", ["ingress"], ["put"], k("recorder/status")),
        _rule("recorder-publish-match", ["egress"], ["declare_subscriber"], k("recorder/status")),
        _rule("recorder-alive", ["ingress"], ["liveliness_token"], k("alive/recorder")),
        # --- `igbt replay --drive` (commands the follower only while no coordinator is alive) ---
        _rule("replay-publish", ["ingress"], ["put"], k("*/command")),
        _rule("replay-publish-match", ["egress"], ["declare_subscriber"], k("*/command")),
        _rule("replay-alive", ["ingress"], ["liveliness_token"], k("alive/replay")),
        _rule("replay-clock", ["ingress"], ["declare_queryable", "reply"], k("clock")),
        _rule("replay-clock-query", ["egress"], ["query"], k("clock")),
        # --- emulated buses (tests, demos); sim/fault is nobody's to publish ---
        _rule("sim-publish", ["ingress"], ["put"], k("*/sim/world")),
        _rule("sim-publish-match", ["egress"], ["declare_subscriber"], k("*/sim/world")),
        _rule("sim-read", ["ingress"], ["declare_subscriber"], k("*/sim/operator", "*/sim/fault")),
        _rule("sim-read-deliver", ["egress"], ["put"], k("*/sim/operator", "*/sim/fault")),
        # --- the viewer: states and statuses ---
        _rule(
            "viewer-read", ["ingress"], ["declare_subscriber"], k("*/state", "coordinator/status", "recorder/status")
        ),
        _rule("viewer-read-deliver", ["egress"], ["put"], k("*/state", "coordinator/status", "recorder/status")),
        # --- shared by the UI, the recorder and replay ---
        _rule("read-all", ["ingress"], ["declare_subscriber"], k("**")),
        _rule("read-all-deliver", ["egress"], ["put"], k("**")),
        _rule("alive-watch", ["ingress"], ["declare_liveliness_subscriber", "liveliness_query"], k("alive/**")),
        _rule("alive-watch-deliver", ["egress"], ["liveliness_token", "reply"], k("alive/**")),
        # --- everyone but the viewer: the rig clock (agents/clock_sync.py) ---
        _rule("clock-ask", ["ingress"], ["query"], k("clock")),
        _rule("clock-ask-reply", ["egress"], ["reply", "declare_queryable"], k("clock")),
    ]
    subjects = [{"id": role, "cert_common_names": [role]} for role in ROLES]
    policies = [
        {
            "id": "coordinator",
            "subjects": ["coordinator"],
            "rules": [
                "coordinator-publish",
                "coordinator-publish-match",
                "coordinator-read",
                "coordinator-read-deliver",
                "coordinator-answer",
                "coordinator-answer-query",
                "coordinator-alive",
                "alive-watch",
                "alive-watch-deliver",
            ],
        },
        {
            "id": "ui",
            "subjects": ["ui"],
            "rules": [
                "ui-publish",
                "ui-publish-match",
                "ui-ask",
                "ui-ask-reply",
                "read-all",
                "read-all-deliver",
                "ui-alive",
                "clock-ask",
                "clock-ask-reply",
                "alive-watch",
                "alive-watch-deliver",
            ],
        },
        {
            "id": "recorder",
            "subjects": ["recorder"],
            "rules": [
                "recorder-publish",
                "recorder-publish-match",
                "read-all",
                "read-all-deliver",
                "recorder-alive",
                "clock-ask",
                "clock-ask-reply",
                "alive-watch",
                "alive-watch-deliver",
            ],
        },
        {
            "id": "replay",
            "subjects": ["replay"],
            "rules": [
                "replay-publish",
                "replay-publish-match",
                "read-all",
                "read-all-deliver",
                "replay-alive",
                "replay-clock",
                "replay-clock-query",
                "clock-ask",
                "clock-ask-reply",
                "alive-watch",
                "alive-watch-deliver",
            ],
        },
        {
            "id": "sim",
            "subjects": ["sim"],
            "rules": [
                "sim-publish",
                "sim-publish-match",
                "sim-read",
                "sim-read-deliver",
                "clock-ask",
                "clock-ask-reply",
            ],
        },
        {"id": "viewer", "subjects": ["viewer"], "rules": ["viewer-read", "viewer-read-deliver"]},
    ]
    for arm, arm_rigs in arms.items():
        p = [f"igbt/{rig}" for rig in arm_rigs]
        own = [f"{x}/{arm}/state" for x in p]
        inbox = [f"{x}/{arm}/command" for x in p] + [f"{x}/control" for x in p]
        ids = [
            f"arm-{arm}-publish",
            f"arm-{arm}-publish-match",
            f"arm-{arm}-read",
            f"arm-{arm}-read-deliver",
            f"arm-{arm}-alive",
        ]
        rules += [
            _rule(ids[0], ["ingress"], ["put"], own),
            # Where its state's subscribers are. Wider than its state: a subscription must lie inside
            # the rule, and a coordinator or UI may subscribe to igbt/<rig>/*/state; knowing that a
            # subscriber exists gives the agent nothing else.
            _rule(ids[1], ["egress"], ["declare_subscriber"], [f"{x}/*/state" for x in p]),
            _rule(ids[2], ["ingress"], ["declare_subscriber"], inbox),
            _rule(ids[3], ["egress"], ["put"], inbox),
            _rule(ids[4], ["ingress"], ["liveliness_token"], [f"{x}/alive/{arm}" for x in p]),
        ]
        subjects.append({"id": f"arm-{arm}", "cert_common_names": [arm]})
        policies.append(
            {"id": f"arm-{arm}", "subjects": [f"arm-{arm}"], "rules": [*ids, "clock-ask", "clock-ask-reply"]}
        )
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def router_acl_json5(rigs: Mapping[str, Sequence[str]], certs_dir: str = "certs", how: str = "") -> str:
    """A whole router config (mutual TLS + the ACL) as JSON5 text with its explanation on top.

    ``certs_dir`` is where ca.pem, router.pem and router.key are, relative to the written file
    (igbt's loader resolves relative paths against the config file's directory)."""
    acl = access_control(rigs)
    d = certs_dir.rstrip("/") + "/" if certs_dir not in ("", ".") else ""
    where = "; ".join(f"{rig}: {', '.join(arms)}" for rig, arms in rigs.items())
    header = f"""\
// igbt-teleop: Zenoh ROUTER with mutual TLS and an access control list (ACL).
// Written by server/zenoh_acl.py{how}; edit the generator, not this file.
//
//   igbt router --zenoh-config THIS_FILE --listen tls/0.0.0.0:7447
//
// Like router-mtls.json5 (TLS; every client presents a certificate signed by the lab CA), plus an
// ACL by certificate common name (CN). Anything not allowed below is DENIED (default_permission).
// Pair with client-mtls.json5 on every process, each with the certificate named after its role
// or arm (`igbt certs`).
//
// Files it reads (relative paths are resolved against THIS file's directory by igbt's loader;
// plain zenohd would resolve them against its working directory):
//   {d}ca.pem       the lab CA (client certificates are checked against it)
//   {d}router.pem   the router's certificate (its SANs hold the host names clients dial)
//   {d}router.key   the router's private key (mode 0600)
//
// Rigs and their arms (rig "*": any rig name):
//   {where}
// Who may do what ("ingress" = a message arriving from that client, "egress" = one the router
// sends to it):
//   arm ARM      (CN = the arm's name)  publish igbt/<rig>/ARM/state, liveliness igbt/<rig>/alive/ARM;
//                receive igbt/<rig>/ARM/command and igbt/<rig>/control, query igbt/<rig>/clock.
//                Nothing else: another arm's state or commands are refused.
//   coordinator  publish igbt/<rig>/*/command and coordinator/status, read states and control,
//                answer queries on igbt/<rig>/control and igbt/<rig>/clock, watch liveliness
//   ui           put control, recorder/control, */sim/operator; query control; read everything
//   recorder     read everything, publish recorder/status
//   replay       `igbt replay --drive`: publish commands, read everything, answer igbt/<rig>/clock
//   sim          emulated buses: publish */sim/world, receive */sim/operator and */sim/fault
//   viewer       read states and statuses only
// Every role but the viewer may query igbt/<rig>/clock (the rig clock). A lab certificate with
// any other CN gets nothing. A rule's key expression must INCLUDE a
// subscription's: a viewer subscribing to igbt/** is refused, not filtered (docs/security.md).
"""
    body = {
        "mode": "router",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": f"{d}ca.pem",
                    "listen_certificate": f"{d}router.pem",
                    "listen_private_key": f"{d}router.key",
                    "enable_mtls": True,
                },
            }
        },
    }
    lines = [header + "{"]
    for key, value in body.items():
        lines.append(f"  {json.dumps(key)}: {json.dumps(value)},")
    lines.append('  "access_control": {')
    lines.append(f'    "enabled": true, "default_permission": {json.dumps(acl["default_permission"])},')
    for part in ("rules", "subjects", "policies"):
        lines.append(f"    {json.dumps(part)}: [")
        lines += [f"      {json.dumps(item)}," for item in acl[part]]
        lines.append("    ],")
    lines.append("  },")
    lines.append("}")
    return "\n".join(lines) + "\n"


def shipped_router_acl() -> str:
    """The text of configs/zenoh/router-acl.json5."""
    return router_acl_json5({"*": SHIPPED_ARMS}, how=" (shipped_router_acl: any rig, the shipped arms)")


if __name__ == "__main__":  # python -m server.zenoh_acl > configs/zenoh/router-acl.json5
    import sys

    from server.cli import run_tool

    sys.exit(run_tool("python -m server.zenoh_acl", lambda: print(shipped_router_acl(), end="")))
