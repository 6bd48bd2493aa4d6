"""A dynamixel-sdk PortHandler with a wider answer timeout, for the emulator tests.

The SDK waits ``bytes * tx_time + 2 * 16 ms + 2 ms`` (about 35 ms) for an answer.
On a loaded 2-core machine (other test suites, demos) the emulator thread can be
descheduled for longer than that, and a test would fail for the machine's sake.
This subclass only adds a margin to that wait; packets, parsing and every other
part of the protocol path are the unchanged SDK's. Tests that expect *no*
answer therefore wait ``ANSWER_MARGIN_MS`` longer.
"""

from __future__ import annotations

from dynamixel_sdk import PortHandler

ANSWER_MARGIN_MS = 150.0


class SimPort(PortHandler):
    """PortHandler whose per-packet answer timeout has ``ANSWER_MARGIN_MS`` of slack."""

    def setPacketTimeout(self, packet_length):
        super().setPacketTimeout(packet_length)
        self.packet_timeout += ANSWER_MARGIN_MS
