"""The 1 kHz exchange's preallocated pieces: the in-place batch decoder refuses what decode_batch
refuses, the recorder keeps every row, and the loop receiver's waits are bounded (issue 11)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tricopter_common import messages as msg
from tricopter_common.runtime import Recorder

KINDS = (msg.Kind.STATES, msg.Kind.ACTUATORS)


def _message(kind: msg.Kind, first: int, n: int, seed: int = 0) -> tuple[msg.BatchEncoder, bytes]:
    enc = msg.BatchEncoder(kind, first, n)
    rng = np.random.default_rng(seed)
    field = "y" if kind == msg.Kind.STATES else "u"
    enc.rec[field] = rng.normal(size=enc.rec[field].shape)
    return enc, enc.pack(7, 7_000_000)


@pytest.mark.parametrize("kind", KINDS)
def test_the_batch_decoder_reads_what_the_encoder_wrote(kind):
    enc, b = _message(kind, 3, 4)
    dec = msg.BatchDecoder(kind, 3, 4)
    assert dec.decode(b) == (7, 7_000_000)
    assert dec.rec.tobytes() == enc.rec.tobytes() and dec.ok.all() and dec.all_ok
    h, recs, ok = msg.decode_batch(b, kind)
    assert np.array_equal(dec.rec, recs) and np.array_equal(dec.ok, ok)


@pytest.mark.parametrize("kind", KINDS)
def test_the_batch_decoder_marks_only_the_records_that_are_not_finite(kind):
    enc, _ = _message(kind, 0, 3)
    field = "y" if kind == msg.Kind.STATES else "u"
    enc.rec[field][1, 2] = np.inf
    enc.rec[field][2, 0] = np.nan
    dec = msg.BatchDecoder(kind, 0, 3)
    dec.decode(enc.pack(1, 0))
    assert dec.ok.tolist() == [True, False, False] and not dec.all_ok
    enc.rec[field][1:] = 0.0
    dec.decode(enc.pack(2, 0))  # the next message is checked afresh
    assert dec.ok.all() and dec.all_ok


def _reason(f, b) -> str | None:
    try:
        f(b)
    except msg.MessageError as exc:
        return exc.reason
    return None


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(KINDS), st.integers(0, 3), st.integers(1, 3),
       st.lists(st.tuples(st.integers(0, 4), st.integers(0, 255)), max_size=4), st.integers(-3, 3))
def test_the_batch_decoder_refuses_what_decode_batch_refuses_and_other_fleets(kind, first, n, flips, cut):
    """Corrupted bytes, truncated or padded messages, another fleet's: the same reasons as
    decode_batch (plus wrong_fleet for a valid message of other vehicles), and a refused message
    leaves the last valid one in place."""
    _, good = _message(kind, 1, 2, seed=1)
    _, b = _message(kind, first, n, seed=2)
    b = bytearray(b)
    for where, value in flips:  # into the header
        b[(where * 5 + value) % msg.HEADER.itemsize] = value
    b = bytes(b[:len(b) + cut] if cut < 0 else b + bytes(cut))
    dec = msg.BatchDecoder(kind, 1, 2)
    dec.decode(good)
    kept = dec.rec.tobytes()
    want = _reason(lambda x: msg.decode_batch(x, kind), b)
    if want is None:
        h = msg.decode_header(b, kind)
        if (h.vehicle, h.count) != (1, 2):
            want = "wrong_fleet"
    got = _reason(dec.decode, b)
    assert got == want
    if got is not None:
        assert dec.rec.tobytes() == kept


def test_the_recorder_keeps_every_row_across_blocks():
    r = Recorder(block=4, t=(), u=(2, 3))  # several blocks
    u = np.zeros((2, 3))
    for k in range(10):
        u[:] = k  # the caller reuses its buffer: the recorder copies
        r.append(k * 0.001, u)
    assert r.n == 10
    assert np.array_equal(r.array("t"), np.arange(10) * 0.001)
    assert r.array("u").shape == (10, 2, 3) and np.array_equal(r.array("u")[:, 0, 0], np.arange(10))
    assert Recorder(t=()).array("t").shape == (0,)


@pytest.fixture
def session():
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")  # this process only: no port
    s = zenoh.open(conf)
    yield s
    s.close()


def test_the_loop_receiver_returns_messages_in_order_and_none_when_the_wait_is_over(session):
    import zenoh

    from tricopter_common.receiver import LoopReceiver

    rx = LoopReceiver(session, "test/lean/rx")
    local = zenoh.Locality.SESSION_LOCAL
    try:
        assert rx.poll() is None
        assert rx.recv(0.05) is None  # the watchdog ends the wait
        session.put("test/lean/rx", b"a", allowed_destination=local)
        session.put("test/lean/rx", b"b", allowed_destination=local)
        assert rx.recv(1.0) == b"a" and rx.poll() == b"b" and rx.poll() is None
        threading.Timer(0.05, lambda: session.put("test/lean/rx", b"c", allowed_destination=local)).start()
        assert rx.recv(5.0) == b"c"  # a message ends a wait
        for timeout in (0.02, 0.01, 0.03, 0.2, 0.01):  # waits of any length, one after the other
            t0 = time.perf_counter()
            assert rx.recv(timeout) is None
            assert time.perf_counter() - t0 >= timeout
        session.put("test/lean/rx", b"", allowed_destination=local)  # an empty put is a message (refused later)
        assert rx.recv(1.0) == b""
        assert rx.wakes >= 1
    finally:
        rx.close()
