"""The simulator's fault chain (pure): a link with no fault costs one call; a fault set at run
time links its wrapper in at once, and a drained delay queue links itself out again."""

from __future__ import annotations

import numpy as np

from vehicle_sim import FaultChain, FunctionChannel


def _chain(seed: int = 0) -> tuple[FaultChain, list[tuple[bytes, float]]]:
    got: list[tuple[bytes, float]] = []
    return FaultChain(FunctionChannel(lambda d, a, t: got.append((d, t))),
                      rng=np.random.default_rng(seed)), got


def test_a_chain_without_faults_is_the_end_link_itself():
    c, got = _chain()
    assert c.bypassed and c.entry is c.end
    for k in range(100):
        c.send(bytes([k]), "gcs", k * 0.01)
    assert len(got) == 100 and c.dropped == 0


def test_loss_set_at_run_time_drops_and_clearing_it_bypasses_again():
    c, got = _chain()
    c.loss.p = 0.5
    assert not c.bypassed
    for _ in range(2000):
        c.send(b"x", "gcs", 0.0)
    assert 800 < c.loss.dropped < 1200 and len(got) == 2000 - c.loss.dropped
    c.loss.p = 0.0
    assert c.bypassed


def test_silence_windows_set_at_run_time_rebuild_the_chain():
    c, got = _chain()
    c.silence.add_window(1.0, 2.0)
    assert not c.bypassed
    for t in (0.5, 1.5, 2.5):
        c.send(b"x", "gcs", t)
    assert [t for _, t in got] == [0.5, 2.5] and c.silence.dropped == 1
    c.silence.windows = ()
    assert c.bypassed
    c.silence.silent = True
    c.send(b"y", "gcs", 3.0)
    assert len(got) == 2 and not c.bypassed
    c.silence.silent = False
    c.silence.windows = [(10.0, 11.0)]
    assert not c.bypassed and c.silence.is_silent(10.5) and not c.silence.is_silent(11.0)


def test_a_delay_queue_still_drains_after_the_latency_goes_to_zero_then_links_itself_out():
    c, got = _chain()
    c.delay.latency_s = 0.2
    c.send(b"a", "gcs", 0.0)
    c.send(b"b", "gcs", 0.05)
    c.delay.latency_s = 0.0
    assert not c.bypassed  # two datagrams are still in flight
    c.send(b"c", "gcs", 0.1)  # no latency any more: due at once, ahead of the two
    c.delay.poll(0.1)
    assert got == [(b"c", 0.1)]
    c.delay.poll(0.3)
    assert got == [(b"c", 0.1), (b"a", 0.2), (b"b", 0.25)]
    assert c.bypassed and c.delay.pending == 0


def test_latency_jitter_reorders_datagrams_reproducibly_and_delivers_each_in_its_window():
    """20 Hz datagrams with 0.05 s latency and up to 0.15 s jitter: every one arrives, none
    before its latency nor after latency + jitter, some overtake others, and the same seed
    delivers them in the same order."""
    orders = []
    for _ in range(2):
        c, got = _chain(seed=11)
        c.delay.latency_s, c.delay.jitter_s = 0.05, 0.15
        assert not c.bypassed
        sent = {}
        for k in range(200):
            t = 0.05 * k
            sent[bytes([k])] = t
            c.send(bytes([k]), "gcs", t)
            c.delay.poll(t)
        c.delay.poll(100.0)
        assert len(got) == 200 and c.delay.pending == 0
        for d, t in got:
            assert 0.05 <= t - sent[d] < 0.2
        order = [d[0] for d, _ in got]
        late = sum(1 for j, k in enumerate(order) if k < max(order[: j + 1]))
        assert 20 < late < 150, late  # out of order: older than one already delivered
        orders.append(order)
        c.delay.jitter_s = c.delay.latency_s = 0.0
        assert c.bypassed  # drained, nothing left to delay
    assert orders[0] == orders[1]
