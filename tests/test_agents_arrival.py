"""agents/arrival.py on a real Zenoh session: one wake-up per drain, samples in arrival order."""

import threading
import time

import zenoh

from agents.agent import drain
from agents.arrival import ArrivalSignal


def _session() -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    return zenoh.open(conf)


def test_the_first_sample_wakes_the_loop_and_order_is_kept():
    session = _session()
    try:
        sub = session.declare_subscriber("test/arrival", zenoh.handlers.RingChannel(16))
        signal = ArrivalSignal(sub, "test")
        pub = session.declare_publisher("test/arrival")
        assert not signal.event.wait(0.1), "no sample: no wake-up"
        for k in range(5):
            pub.put(str(k).encode())
        assert signal.event.wait(2.0), "the first sample must wake the loop"
        time.sleep(0.1)  # let the other four reach the ring
        got = []
        first = signal.kept()
        assert first is not None and not signal.event.is_set()
        got.append(first.payload.to_bytes())
        drain(sub, lambda s: got.append(s.payload.to_bytes()))
        signal.rearm()
        assert got == [b"0", b"1", b"2", b"3", b"4"]
        # Re-armed: the next sample wakes it again, once.
        pub.put(b"5")
        assert signal.event.wait(2.0)
        assert signal.kept().payload.to_bytes() == b"5"
        signal.rearm()
        signal.close()
        sub.undeclare()
    finally:
        session.close()


def test_a_flood_wakes_the_loop_once_per_drain():
    session = _session()
    try:
        sub = session.declare_subscriber("test/flood", zenoh.handlers.RingChannel(16))
        signal = ArrivalSignal(sub, "flood")
        pub = session.declare_publisher("test/flood")
        stop = threading.Event()

        def flood():
            while not stop.is_set():
                pub.put(b"x")

        th = threading.Thread(target=flood, daemon=True)
        th.start()
        wakes = 0
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            if signal.event.wait(0.05):
                wakes += 1
                signal.kept()
                drain(sub, lambda s: None)
                signal.rearm()
            time.sleep(0.01)  # a 100 Hz loop
        stop.set()
        th.join()
        assert 10 <= wakes <= 60, wakes  # about one a tick, not one a sample
        signal.close()
        sub.undeclare()
    finally:
        session.close()
