"""Embedding ahead: the network runs on each new submap in the background while the caller goes on reading pings
and building the next submap, so on 2 cores the two overlap.

Background = a worker process (the default network: no GIL shared with the caller; measured 0.23 s per submap
vs 0.33 s in a thread on `tiny`) or a thread (any ``embed`` callable). Submaps come back in submission order with
``features`` set, so results are identical to embedding in line.
"""
from __future__ import annotations

import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable, Iterator

from ..types import Submap, SubmapFeatures

class EmbedAhead:
    """``submit(submap)``; ``ready()`` yields the submaps whose features are done, in order; ``drain()`` waits.

    ``background=False`` embeds in ``submit`` (in line). At most ``max_pending`` submaps wait: ``ready()``
    blocks on the oldest beyond that, so memory and latency stay bounded.
    """

    def __init__(self, embed: Callable[[Submap], SubmapFeatures] | None, background: bool = True,
                 max_pending: int = 32, worker_kwargs: dict | None = None, num_workers: int = 1):
        """``worker_kwargs`` (SubmapEmbedder arguments) → a worker process builds and runs the network (``embed``
        unused; ``num_workers`` processes take submaps in turn); otherwise ``embed`` runs in a thread
        (``background``) or in ``submit``."""
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.embed, self.max_pending = embed, max_pending
        self.time_s = 0.0  # total embedding time (in the worker when background)
        self._pool = None
        self._process = worker_kwargs is not None
        if self._process:
            from .embed_worker import EmbedWorker
            self._workers = [EmbedWorker(dict(worker_kwargs)) for _ in range(max(1, num_workers))]
            self._turn = 0
        elif background:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="embed")
        self._pending: deque[tuple[Submap, Future | None]] = deque()

    def wait_ready(self) -> None:
        """Worker process: block until the network is loaded; re-raise its error (bad weights) here."""
        if self._process:
            for w in self._workers:
                w.wait_ready()

    def _timed(self, submap: Submap) -> tuple[SubmapFeatures, float]:
        t0 = time.perf_counter()
        features = self.embed(submap)
        return features, time.perf_counter() - t0

    def submit(self, submap: Submap) -> None:
        if submap.features is not None:
            self._pending.append((submap, None))
        elif self._process:  # the workers take submaps in turn; answers are collected in submission order
            worker = self._workers[self._turn % len(self._workers)]
            self._turn += 1
            self._pending.append((submap, worker.submit(submap)))
        elif self._pool is not None:
            self._pending.append((submap, self._pool.submit(self._timed, submap)))
        else:
            submap.features, dt = self._timed(submap)
            self.time_s += dt
            self._pending.append((submap, None))

    def _pop(self) -> Submap:
        submap, fut = self._pending.popleft()
        if fut is not None:
            submap.features, dt = fut.result()  # re-raises the worker's exception here
            self.time_s += dt
        return submap

    def ready(self) -> Iterator[Submap]:
        while self._pending and (len(self._pending) > self.max_pending or self._pending[0][1] is None
                                 or self._pending[0][1].done()):
            yield self._pop()

    def drain(self) -> Iterator[Submap]:
        while self._pending:
            yield self._pop()

    def abandon(self) -> list[Submap]:
        """Stop now (interrupt): the submaps still waiting, features unset where not computed yet."""
        out = []
        while self._pending:
            submap, fut = self._pending.popleft()
            if fut is not None and fut.done() and not fut.cancelled() and fut.exception() is None:
                submap.features, dt = fut.result()
                self.time_s += dt
            elif fut is not None:
                fut.cancel()
            out.append(submap)
        return out

    def close(self) -> None:
        if self._process:
            for w in self._workers:
                w.close()
        elif self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
