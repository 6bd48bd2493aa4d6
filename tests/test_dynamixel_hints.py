"""The bus errors' hints fit the bus kind: an emulated bus (a pty) is not checked with `igbt scan`."""

import os

import pytest

from agents.dynamixel.config import ErrorBudget
from agents.dynamixel.transport import Transport


@pytest.fixture()
def pty_path():
    master, slave = os.openpty()
    yield os.ttyname(slave)
    os.close(slave)
    os.close(master)


def test_a_pty_is_an_emulated_bus_and_its_hints_say_so(pty_path):
    tx = Transport(None, pty_path, ErrorBudget())
    assert tx.emulated
    for text in (tx._hint_no_answer(), tx._hint_budget()):
        assert "emulated bus" in text and "igbt emulate" in text
        assert "igbt scan" not in text and "igbt doctor" not in text and pty_path not in text


def test_a_real_port_gets_the_cable_and_scan_hints():
    tx = Transport(None, "/dev/null", ErrorBudget())  # a character device, not a pty
    assert not tx.emulated
    assert "`igbt scan --port /dev/null`" in tx._hint_no_answer() and "emulate" not in tx._hint_no_answer()
    assert "`igbt doctor --port /dev/null`" in tx._hint_budget() and "emulate" not in tx._hint_budget()
