"""Fuzzing ``mascore.wire.decode``: every input decodes into a valid envelope or
raises :class:`mascore.errors.WireError` with a known reason and one line."""

from __future__ import annotations

import math

import msgpack
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fuzzlib import count, mutated, one_line, values
from mascore import wire
from mascore.errors import WireError

RUN = "r-fuzz"
NOW = 50_000_000_000
VALID = {"v": wire.VERSION, "run": RUN, "k": "obs", "src": 2, "seq": 7, "t": NOW - 10**9,
         "x": [0.1, -0.2, 0.3, 0.4], "aux": {"y": [1.0, 2.0]}}
DIMS = {("obs", 2): 4, ("obs", 0): 2}
SENDERS = {0: 0, 2: 2}
SETTINGS = settings(max_examples=3000, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def check(payload: bytes) -> None:
    count("wire.decode")
    try:
        env = wire.decode(payload, run=RUN, senders=SENDERS, dims=DIMS, now_ns=NOW)
    except WireError as e:
        assert e.reason in wire.REJECT_REASONS, e.reason
        assert one_line(e), str(e)
        return
    # Accepted: a valid record, nothing a receiver has to check again.
    assert env.run == RUN and env.kind in wire.KINDS and env.src in SENDERS
    assert isinstance(env.seq, int) and env.seq >= 0 and isinstance(env.t_ns, int)
    assert len(env.x) == DIMS[(env.kind, env.src)]
    assert all(isinstance(v, float) and math.isfinite(v) for v in env.x)
    for k, vs in env.aux.items():
        assert isinstance(k, str) and all(math.isfinite(v) for v in vs)
    assert NOW - 60 * 10**9 <= env.t_ns <= NOW + 10**9


def test_the_valid_envelope_decodes():
    env = wire.decode(msgpack.packb(VALID), run=RUN, senders=SENDERS, dims=DIMS, now_ns=NOW)
    assert env.x == tuple(VALID["x"])


@SETTINGS
@given(st.binary(max_size=300))
def test_random_bytes(payload):
    check(payload)


@settings(SETTINGS, max_examples=4000)
@given(mutated(VALID))
def test_mutated_envelopes(doc):
    try:
        payload = msgpack.packb(doc, use_bin_type=True)
    except (OverflowError, ValueError, TypeError):
        return  # not representable in msgpack: nothing a peer could send
    check(payload)


@settings(max_examples=1000, deadline=None)
@given(st.dictionaries(st.text(max_size=4), values, max_size=12))
def test_random_maps(doc):
    try:
        payload = msgpack.packb(doc, use_bin_type=True)
    except (OverflowError, ValueError, TypeError):
        return
    check(payload)


@settings(max_examples=500, deadline=None)
@given(st.integers(1, len(msgpack.packb(VALID)) - 1))
def test_truncated_envelopes(n):
    check(msgpack.packb(VALID)[:n])


def test_oversized_and_deep():
    check(b"\x91" * 100_000)                     # 100,000 nested one-element arrays
    check(msgpack.packb({**VALID, "x": [0.0] * 20_000}))
    check(msgpack.packb({**VALID, "aux": {str(k): [1.0] for k in range(10_000)}}))
