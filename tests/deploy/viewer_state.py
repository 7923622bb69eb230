"""What the Rerun web viewer has ingested and where its time cursor is.

The viewer's page keeps its ``WebHandle`` in ``window._handle``;
``viewer_state()`` returns the Viewer Control API's encoded
``rerun.viewer_control.v1alpha1.GetStateResponse`` (protobuf).  This module
decodes the few fields the browser test reads, from the wire format alone (no
protobuf dependency):

- ``GetStateResponse.recordings`` (3): ``ViewerRecording``
  - ``store_id`` (1), ``timelines`` (2): ``ViewerTimeline``, ``current_time`` (3):
    ``TimeCursor``, ``play_state`` (5)
- ``ViewerTimeline``: ``timeline`` (1): ``Timeline {name (1)}``, ``time_range`` (3):
  ``TimeRange {start (1), end (2)}``, ``current_time`` (4): ``TimelineTime {time (1)}``
- ``TimeCursor``: ``timeline`` (1), ``time`` (3): ``TimelineTime``

The field numbers are those of the descriptor embedded in the viewer of
rerun-sdk 0.46; ``test_viewer_state.py`` pins them against a live viewer.
Times of a duration timeline are integer nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

#: ``JSON.stringify``-able state of the page: the bytes of ``viewer_state()``, or null
#: before the viewer has started.
STATE_JS = ("(() => { try { return window._handle ? Array.from(window._handle.viewer_state())"
            " : null } catch (e) { return 'error: ' + e } })()")

PLAY_STATES = {0: "unspecified", 1: "paused", 2: "playing", 3: "following"}


def _varint(b: bytes, i: int) -> tuple[int, int]:
    v = s = 0
    while True:
        x = b[i]
        i += 1
        v |= (x & 0x7F) << s
        s += 7
        if x < 0x80:
            return v, i


def fields(b: bytes) -> list[tuple[int, int | bytes]]:
    """The (field number, value) pairs of one protobuf message: varints as int, the
    length-delimited as bytes (fixed32/64 as bytes too)."""
    out: list[tuple[int, int | bytes]] = []
    i = 0
    while i < len(b):
        key, i = _varint(b, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            v, i = _varint(b, i)
            out.append((num, v))
        elif wt == 2:
            n, i = _varint(b, i)
            out.append((num, bytes(b[i:i + n])))
            i += n
        elif wt == 1:
            out.append((num, bytes(b[i:i + 8])))
            i += 8
        elif wt == 5:
            out.append((num, bytes(b[i:i + 4])))
            i += 4
        else:
            raise ValueError(f"protobuf wire type {wt} at byte {i}")
    if i != len(b):
        raise ValueError("truncated protobuf message")
    return out


def _one(fl, num, default=None):
    for n, v in fl:
        if n == num:
            return v
    return default


def _signed(v: int) -> int:
    return v - (1 << 64) if v >= 1 << 63 else v


def _time(b: bytes | None) -> int | None:
    return None if b is None else _signed(_one(fields(b), 1, 0))


@dataclass(frozen=True)
class Timeline:
    name: str
    start_ns: int | None
    end_ns: int | None
    cursor_ns: int | None


@dataclass(frozen=True)
class Recording:
    store_id: str
    timelines: dict[str, Timeline]
    cursor_timeline: str | None
    cursor_ns: int | None
    play_state: str


def recordings(state: bytes) -> list[Recording]:
    """The recordings of a ``GetStateResponse``."""
    out = []
    for num, rb in fields(state):
        if num != 3:
            continue
        rf = fields(rb)
        tls = {}
        for n, tb in rf:
            if n != 2:
                continue
            tf = fields(tb)
            name = _one(fields(_one(tf, 1, b"")), 1, b"").decode()
            rng = _one(tf, 3)
            start = end = None
            if rng is not None:
                r = fields(rng)
                start, end = _signed(_one(r, 1, 0)), _signed(_one(r, 2, 0))
            tls[name] = Timeline(name, start, end, _time(_one(tf, 4)))
        cur = _one(rf, 3)
        cur_tl = cur_ns = None
        if cur is not None:
            cf = fields(cur)
            cur_tl = _one(fields(_one(cf, 1, b"")), 1, b"").decode() or None
            cur_ns = _time(_one(cf, 3))
        out.append(Recording(_one(rf, 1, b"").decode(), tls, cur_tl, cur_ns,
                             PLAY_STATES.get(_one(rf, 5, 0), str(_one(rf, 5, 0)))))
    return out
