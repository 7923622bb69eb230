"""Where an experiment's runs execute: one small seam, three implementations.

An :class:`Executor` takes independent tasks (a key, a picklable function and its
arguments) and hands back ``(key, result)`` as they finish. The experiment code does not know which one runs it:

- :class:`Serial` runs them in this process, one after another (tests, ``--workers 1``);
- :class:`LocalPool` runs them in a pool of worker processes (``--workers N``, default every
  core);
- :class:`DaskCluster` sends them to a running Dask ``distributed`` scheduler
  (``--scheduler tcp://host:8786``), so a map of thousands of points spreads over many
  machines. A task may ask for worker resources (``{"live": 1}``: a worker host takes one
  live run at a time, ``dask worker --resources live=1``).

Results are the same whichever executor runs the tasks: each task is a pure function of
its arguments (the simulation is deterministic), and the caller orders the results by key.
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Mapping

__all__ = ["Executor", "Serial", "LocalPool", "DaskCluster", "cores"]


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class Executor:
    """Runs submitted tasks; :meth:`next_done` hands back one finished ``(key, result)``."""

    workers = 1
    #: Whether tasks run on other hosts (a live run then takes a worker's ``live`` resource).
    remote = False

    def submit(self, key: Any, fn: Callable[..., Any], args: tuple,
               resources: Mapping[str, float] | None = None) -> None:
        raise NotImplementedError

    def next_done(self) -> tuple[Any, Any]:
        """Block until one submitted task is done; its key and result (its error raised)."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Serial(Executor):
    """In this process, in the order submitted."""

    def __init__(self) -> None:
        self._queue: deque = deque()

    def submit(self, key, fn, args, resources=None):
        self._queue.append((key, fn, args))

    def next_done(self):
        key, fn, args = self._queue.popleft()
        return key, fn(*args)


class LocalPool(Executor):
    """A pool of ``workers`` processes (default: every core)."""

    def __init__(self, workers: int | None = None, preload: tuple[str, ...] = (
            "agentd.simulate", "scenario")) -> None:
        import importlib

        for m in preload:          # imported once here: forked workers start with them
            importlib.import_module(m)
        self.workers = max(1, int(workers or cores()))
        self._pool = ProcessPoolExecutor(max_workers=self.workers)
        self._pending: dict = {}

    def submit(self, key, fn, args, resources=None):
        self._pending[self._pool.submit(fn, *args)] = key

    def next_done(self):
        done, _ = wait(self._pending, return_when=FIRST_COMPLETED)
        fut = min(done, key=lambda f: str(self._pending[f]))   # one at a time, stably
        return self._pending.pop(fut), fut.result()

    def close(self):
        self._pool.shutdown(cancel_futures=True)


class DaskCluster(Executor):
    """A Dask ``distributed`` scheduler at ``address`` (``tcp://host:8786``).

    The workers need this package installed (``pip install mas-delay[cluster]``), as any
    Dask worker needs the code it runs.
    """

    remote = True

    def __init__(self, address: str, timeout: float = 30.0) -> None:
        try:
            from distributed import Client, as_completed
        except ImportError:  # pragma: no cover - the extra is missing
            from mascore.errors import ConfigError

            raise ConfigError("--scheduler: Dask's distributed is not installed (pip "
                              "install 'mas-delay[cluster]')") from None
        try:
            self._client = Client(address, timeout=timeout)
        except OSError as exc:
            from mascore.errors import ConfigError

            raise ConfigError(f"--scheduler: cannot reach {address}: {exc}") from None
        self.workers = max(1, sum(self._client.nthreads().values()))
        self._done = as_completed()
        self._keys: dict = {}
        self._n = 0

    def submit(self, key, fn, args, resources=None):
        self._n += 1
        fut = self._client.submit(fn, *args, key=f"mas-experiment-{self._n}", pure=False,
                                  resources=dict(resources) if resources else None)
        self._keys[fut.key] = key
        self._done.add(fut)

    def next_done(self):
        fut = next(self._done)
        return self._keys.pop(fut.key), fut.result()

    def close(self):
        self._client.close()
