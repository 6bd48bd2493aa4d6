"""Which link carries a process's samples and its requests, as Zenoh opened them.

The rig config asks for a UDP link beside TCP (agents/zenoh_session.py's ``sample_link``), but a
firewall may have kept it from opening, or a failing socket may have closed it since. What a
process reports (``ArmState.sample_link``, the UI's link panel) is therefore read from the
session's live links (``session.info.links()``), not from its config.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol

import zenoh


class _Link(Protocol):
    @property
    def dst(self) -> object: ...

    @property
    def reliability(self) -> object: ...


def _proto(link: _Link) -> str:
    return str(link.dst).split("/", 1)[0]


def paths_of(links: Iterable[_Link]) -> tuple[str, str]:
    """``(samples, requests)``: the protocol of the link each travels on ("" when none is open).

    Zenoh sends a best-effort message on a best-effort link when there is one, else on any link;
    a reliable message on a reliable link when there is one (agents/delivery.py).
    """
    links = list(links)
    best_effort = [lk for lk in links if lk.reliability == zenoh.Reliability.BEST_EFFORT]
    reliable = [lk for lk in links if lk.reliability != zenoh.Reliability.BEST_EFFORT]
    requests = _proto(reliable[0]) if reliable else (_proto(links[0]) if links else "")
    samples = _proto(best_effort[0]) if best_effort else requests
    return samples, requests


def paths(session: zenoh.Session) -> tuple[str, str]:
    """``(samples, requests)`` of an open session, e.g. ``("udp", "tcp")`` or ``("tcp", "tcp")``."""
    try:
        return paths_of(session.info.links())
    except zenoh.ZError:  # a closing session
        return "", ""
