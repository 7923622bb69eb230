"""An agent's checkpoint: its model state and identity, in a self-checking file.

Format (``docs/faults-checkpoint.md``)::

    magic   8 bytes  b"MASCKPT\\n"
    version 4 bytes  unsigned, big endian (FORMAT_VERSION)
    length  8 bytes  unsigned, big endian: bytes of the payload
    sha256 32 bytes  of the payload
    payload          msgpack map: identity (run, epoch_ns, agent, scenario, dt_ns),
                     the model state (k, layout, s, aw, u as float64 bytes; mask,
                     sample_t_ns, u_t_ns, stale, unexpected, stale_ticks) and the
                     driver's counters (runtime)

:func:`encode` and :func:`decode` are pure; :func:`write_checkpoint` replaces
``agent<i>.ckpt`` atomically (temp file in the same directory, fsync, the
current file kept as ``agent<i>.ckpt.prev``, rename, fsync of the directory);
:func:`load_checkpoint` reads the newest usable one, saying in one line per
refused file what is wrong with it; :class:`CheckpointWriter` writes from a
background thread, off the agent's tick.
"""

from __future__ import annotations

import hashlib
import os
import struct
import threading
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import msgpack
import numpy as np

from agentd.state import AgentState, StateLayout

__all__ = ["MAGIC", "FORMAT_VERSION", "CheckpointError", "Identity", "Checkpoint", "encode",
           "decode", "check_identity", "checkpoint_paths", "write_checkpoint",
           "load_checkpoint", "Loaded", "CheckpointWriter"]

MAGIC = b"MASCKPT\n"
FORMAT_VERSION = 1
_HEAD = struct.Struct(">8sIQ32s")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message says why (one line)."""


@dataclass(frozen=True)
class Identity:
    """Whose checkpoint: it is only ever restored into the same run, epoch, agent,
    scenario design (``Scenario.hash``) and tick length."""

    run: str
    epoch_ns: int
    agent: int
    scenario: str
    dt_ns: int


@dataclass(frozen=True)
class Checkpoint:
    """A decoded checkpoint: identity, the model state at tick ``state.k`` (before
    that tick's step) and the driver's counters."""

    identity: Identity
    state: AgentState
    runtime: Mapping = field(default_factory=dict)

    @property
    def t(self) -> float:
        """Scenario seconds of the state."""
        return self.state.k * self.identity.dt_ns / 1e9


# --------------------------------------------------------------------------- pure


def _f64(a) -> bytes:
    return np.ascontiguousarray(a, dtype="<f8").tobytes()


def encode(identity: Identity, state: AgentState, runtime: Mapping | None = None) -> bytes:
    """The file content of a checkpoint of ``state`` (header and payload)."""
    lay = state.layout
    payload = msgpack.packb({
        "run": identity.run, "epoch_ns": int(identity.epoch_ns), "agent": int(identity.agent),
        "scenario": identity.scenario, "dt_ns": int(identity.dt_ns),
        "k": int(state.k), "layout": [lay.n, lay.n0, lay.L, lay.p, lay.nz],
        "s": _f64(state.s), "aw": _f64(state.aw), "u": _f64(state.u), "mask": int(state.mask),
        "sample_t_ns": [int(v) for v in state.sample_t_ns], "u_t_ns": int(state.u_t_ns),
        "stale": {str(k): int(v) for k, v in state.stale.items()},
        "unexpected": int(state.unexpected),
        "stale_ticks": [int(v) for v in state.stale_ticks],
        "runtime": dict(runtime or {}),
    }, use_bin_type=True)
    return _HEAD.pack(MAGIC, FORMAT_VERSION, len(payload), hashlib.sha256(payload).digest()) \
        + payload


def _field(d: Mapping, name: str, typ, what: str):
    v = d.get(name)
    if isinstance(v, bool) or not isinstance(v, typ):
        raise CheckpointError(f"bad payload: {name} is not {what}")
    return v


def _ints(d: Mapping, name: str, n: int) -> list[int]:
    v = _field(d, name, list, "a list")
    if len(v) != n or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
        raise CheckpointError(f"bad payload: {name} is not {n} integers")
    return list(v)


def _vector(d: Mapping, name: str, n: int) -> np.ndarray:
    b = _field(d, name, bytes, "bytes")
    if len(b) != 8 * n:
        raise CheckpointError(f"bad payload: {name} holds {len(b)} bytes, expected {8 * n}")
    return np.frombuffer(b, dtype="<f8").astype(float)


def decode(data: bytes) -> Checkpoint:
    """Check and decode a checkpoint file's content.

    Raises
    ------
    CheckpointError
        ``truncated (412 of 980 bytes)``, ``not a checkpoint (bad magic)``,
        ``format version 2, expected 1``, ``checksum mismatch``, ``bad payload: ...``.
    """
    n = len(data)
    if n < _HEAD.size:
        if data[:min(n, 8)] != MAGIC[:min(n, 8)]:
            raise CheckpointError("not a checkpoint (bad magic)")
        raise CheckpointError(f"truncated ({n} of at least {_HEAD.size} bytes)")
    magic, version, length, digest = _HEAD.unpack_from(data)
    if magic != MAGIC:
        raise CheckpointError("not a checkpoint (bad magic)")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"format version {version}, expected {FORMAT_VERSION}")
    want = _HEAD.size + length
    if n < want:
        raise CheckpointError(f"truncated ({n} of {want} bytes)")
    if n > want:
        raise CheckpointError(f"{n - want} bytes after the payload ({n} of {want} bytes)")
    payload = data[_HEAD.size:]
    if hashlib.sha256(payload).digest() != digest:
        raise CheckpointError("checksum mismatch")
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as e:         # msgpack raises several types for bad input
        raise CheckpointError(f"bad payload ({type(e).__name__})") from None
    if not isinstance(d, dict):
        raise CheckpointError("bad payload: not a map")
    ident = Identity(_field(d, "run", str, "a string"), _field(d, "epoch_ns", int, "an integer"),
                     _field(d, "agent", int, "an integer"),
                     _field(d, "scenario", str, "a string"), _field(d, "dt_ns", int, "an integer"))
    n_, n0, L, p, nz = _ints(d, "layout", 5)
    if min(n_, n0, L, p, nz) < 0 or n_ < 1:
        raise CheckpointError("bad payload: layout has a negative dimension")
    lay = StateLayout(n_, n0, L, p, nz)
    stale = _field(d, "stale", dict, "a map")
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in stale.values()):
        raise CheckpointError("bad payload: stale counts are not integers")
    k = _field(d, "k", int, "an integer")
    if k < 0:
        raise CheckpointError(f"bad payload: tick {k} < 0")
    state = AgentState(
        k=k, s=_vector(d, "s", lay.size), layout=lay, aw=_vector(d, "aw", L),
        mask=_field(d, "mask", int, "an integer"), sample_t_ns=_ints(d, "sample_t_ns", L),
        u_t_ns=_field(d, "u_t_ns", int, "an integer"), u=_vector(d, "u", p), stale=dict(stale),
        unexpected=_field(d, "unexpected", int, "an integer"),
        stale_ticks=_ints(d, "stale_ticks", L))
    return Checkpoint(ident, state, _field(d, "runtime", dict, "a map"))


def check_identity(ck: Checkpoint, want: Identity, layout: StateLayout | None = None) -> None:
    """Refuse a checkpoint of another run, epoch, agent, scenario design or tick length
    (or, given ``layout``, of another state layout)."""
    got = ck.identity
    for name, label in (("run", "run id"), ("epoch_ns", "epoch"), ("agent", "agent"),
                        ("scenario", "scenario hash"), ("dt_ns", "dt_ns")):
        a, b = getattr(got, name), getattr(want, name)
        if a != b:
            shown = (lambda v: f"{v[:12]}...") if name == "scenario" else repr
            raise CheckpointError(f"{label} {shown(a)}, expected {shown(b)}")
    if layout is not None and ck.state.layout != layout:
        raise CheckpointError(f"state layout {ck.state.layout}, expected {layout}")


# --------------------------------------------------------------------------- files


def checkpoint_paths(directory, agent: int) -> tuple[Path, Path, Path]:
    """``(agent<i>.ckpt, agent<i>.ckpt.prev, .agent<i>.ckpt.tmp)`` in ``directory``."""
    d = Path(directory)
    return d / f"agent{agent}.ckpt", d / f"agent{agent}.ckpt.prev", d / f".agent{agent}.ckpt.tmp"


def _fsync_dir(d: Path) -> None:
    fd = os.open(d, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_checkpoint(directory, agent: int, data: bytes, *, rotate: bool = True,
                     fsync: bool = True) -> Path:
    """Replace ``agent<i>.ckpt`` with ``data`` atomically; returns its path.

    ``data`` goes to ``.agent<i>.ckpt.tmp`` (flushed and fsynced); with
    ``rotate`` the current ``agent<i>.ckpt`` becomes ``agent<i>.ckpt.prev``;
    then the temp file is renamed over ``agent<i>.ckpt`` and the directory is
    fsynced.  A crash at any point leaves the final name holding a whole
    checkpoint or nothing, and ``.prev`` the one before.
    """
    cur, prev, tmp = checkpoint_paths(directory, agent)
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        if fsync:
            os.fsync(f.fileno())
    if rotate and cur.exists():
        os.replace(cur, prev)
    os.replace(tmp, cur)
    if fsync:
        _fsync_dir(cur.parent)
    return cur


@dataclass(frozen=True)
class Loaded:
    """What :func:`load_checkpoint` found: the checkpoint (None: start fresh), the
    file it came from, and each refused file with the reason."""

    checkpoint: Checkpoint | None
    path: Path | None
    refused: tuple[tuple[Path, str], ...] = ()

    @property
    def current_refused(self) -> bool:
        """``agent<i>.ckpt`` was there but refused (do not rotate it into ``.prev``)."""
        return any(p.suffix == ".ckpt" for p, _ in self.refused)


def load_checkpoint(directory, want: Identity, layout: StateLayout | None = None,
                    warn: Callable[[str], None] | None = None,
                    now_ns: int | None = None) -> Loaded:
    """The newest usable checkpoint of ``want.agent`` in ``directory``.

    Tries ``agent<i>.ckpt``, then ``agent<i>.ckpt.prev``.  Each file that is
    there but unusable (unreadable, truncated, garbage, another identity) is
    refused with one line to ``warn``, e.g. ``agent 3: checkpoint
    DIR/agent3.ckpt refused: truncated (412 of 980 bytes)``; when files were
    there and none is usable, one more line says the agent starts fresh.  No
    file at all (a first start) says nothing.  Given ``now_ns`` (the current
    scenario time), a checkpoint more than a tick later is refused too.
    """
    say = warn or (lambda s: None)
    refused = []
    for path in checkpoint_paths(directory, want.agent)[:2]:
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            continue
        except OSError as e:
            why = f"cannot read ({e.strerror or e})"
        else:
            try:
                ck = decode(data)
                check_identity(ck, want, layout)
                t_ns = ck.state.k * want.dt_ns
                if now_ns is not None and t_ns > now_ns + want.dt_ns:
                    raise CheckpointError(f"its time t={t_ns / 1e9:.3f} is after the run's "
                                          f"current t={now_ns / 1e9:.3f}")
            except CheckpointError as e:
                why = str(e)
            else:
                return Loaded(ck, path, tuple(refused))
        say(f"agent {want.agent}: checkpoint {path} refused: {why}")
        refused.append((path, why))
    if refused:
        say(f"agent {want.agent}: no usable checkpoint in {directory}: starting fresh")
    return Loaded(None, None, tuple(refused))


class CheckpointWriter:
    """Writes an agent's checkpoints from a background thread.

    :meth:`submit` (the agent's tick) only hands a copy of the state over; the
    thread encodes and writes it (:func:`write_checkpoint`).  A checkpoint
    submitted while the previous one is still being written replaces the one
    waiting (``superseded``): the newest wins, nothing queues up.  A write
    that fails (disk full, directory removed) is counted and reported once.

    Parameters
    ----------
    directory : path-like
        Created if missing.
    identity : Identity
    rotate_first : bool
        Whether the first write keeps the current file as ``.prev`` (False
        after the current file was refused at start: a refused file must not
        push the good ``.prev`` out).
    warn : callable, optional
        Gets the one line of the first failed write.
    fsync : bool
        fsync the file and the directory (tests may turn it off).
    """

    def __init__(self, directory, identity: Identity, *, rotate_first: bool = True,
                 warn: Callable[[str], None] | None = None, fsync: bool = True) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.identity = identity
        self._rotate = rotate_first
        self._warn = warn
        self._fsync = fsync
        self._cv = threading.Condition()
        self._pending: tuple[AgentState, dict] | None = None
        self._busy = False
        self._closed = False
        self.written = 0
        self.superseded = 0
        self.errors = 0
        self.last_k: int | None = None
        self.write_ns = array("q")
        self.size = 0
        self._thread = threading.Thread(target=self._run, name=f"ckpt-agent{identity.agent}",
                                        daemon=True)
        self._thread.start()

    def submit(self, state: AgentState, runtime: Mapping | None = None) -> None:
        """Hand over a checkpoint of ``state`` (copied here; the caller may go on)."""
        snap = (state.copy(), dict(runtime or {}))
        with self._cv:
            if self._pending is not None:
                self.superseded += 1
            self._pending = snap
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._closed:
                    self._cv.wait()
                if self._pending is None:
                    return
                state, runtime = self._pending
                self._pending = None
                self._busy = True
            c0 = time.perf_counter_ns()
            try:
                data = encode(self.identity, state, runtime)
                write_checkpoint(self.dir, self.identity.agent, data, rotate=self._rotate,
                                 fsync=self._fsync)
            except OSError as e:
                self.errors += 1
                if self.errors == 1 and self._warn is not None:
                    self._warn(f"agent {self.identity.agent}: checkpoint write to {self.dir} "
                               f"failed ({e.strerror or e}); further failures only counted")
            else:
                self.written += 1
                self.size = len(data)
                self.last_k = state.k
                self._rotate = True
                self.write_ns.append(time.perf_counter_ns() - c0)
            with self._cv:
                self._busy = False
                self._cv.notify_all()

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until nothing is pending or being written; False on timeout."""
        end = time.monotonic() + timeout
        with self._cv:
            while self._pending is not None or self._busy:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def close(self, timeout: float = 5.0) -> None:
        """Write what is pending, then stop the thread."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(timeout)

    def stats(self) -> dict:
        w = np.frombuffer(self.write_ns, dtype=np.int64) if len(self.write_ns) else None
        return {"dir": str(self.dir), "written": self.written, "superseded": self.superseded,
                "errors": self.errors, "bytes": self.size,
                "last_t": None if self.last_k is None else self.last_k * self.identity.dt_ns / 1e9,
                "write_ms": {"p50": None if w is None else float(np.percentile(w, 50)) / 1e6,
                             "max": None if w is None else float(w.max()) / 1e6}}
