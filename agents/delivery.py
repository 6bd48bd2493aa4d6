"""How each kind of traffic travels: latest-value samples best-effort, everything else reliable.

States, commands, an emulated arm's ground truth and a virtual operator's push are *samples*: a
lost one is replaced by the next one a few milliseconds later, so none may wait behind a
retransmission. Control requests, recorder control and status are *requests and reports*: each
must arrive, and a few milliseconds later does no harm.

Zenoh picks a link per message by its reliability (issue 16; zenoh's unicast transport selects
the link whose reliability matches, falling back to any link). A session connected to its router
over both ``tcp/HOST:PORT`` and ``udp/HOST:PORT`` (agents/zenoh_session.py, ``sample_link``)
therefore carries samples on UDP, where a lost datagram costs one sample and nothing else, and
the rest on TCP. A session with only a TCP link (one host on loopback) carries both on TCP, as
before. docs/multi-host.md has the measurements behind the choice.
"""

from __future__ import annotations

import zenoh


def sample_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher of latest-value samples (states, commands, ground truth, operator input).

    Best effort (on the UDP link where there is one), dropped rather than queued when the link
    is congested (a queued sample is a stale one), at Zenoh's real-time priority so that status
    and recordings never hold a sample back, and express (sent at once, not batched).
    """
    return session.declare_publisher(
        key,
        reliability=zenoh.Reliability.BEST_EFFORT,
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.REAL_TIME,
        express=True,
    )


def request_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher of requests that must each arrive (mode switch, stop, recorder control).

    Reliable (the TCP link), blocking rather than dropping under congestion, at interactive
    priority (ahead of status, behind samples), express.
    """
    return session.declare_publisher(
        key,
        reliability=zenoh.Reliability.RELIABLE,
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.INTERACTIVE_HIGH,
        express=True,
    )


def status_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher of periodic status reports (coordinator, recorder): reliable, normal priority.

    A congested link drops a report rather than blocking the process that writes it: the next
    report (at least 50 Hz for the coordinator) says everything the dropped one said.
    """
    return session.declare_publisher(
        key,
        reliability=zenoh.Reliability.RELIABLE,
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.DATA,
    )
