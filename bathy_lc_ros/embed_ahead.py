"""Embedding ahead: the network runs on each new submap in a background thread while the caller goes on
reading pings and building the next submap (torch and numpy release the GIL, so on 2 cores the two overlap).

Submaps come back in submission order with ``features`` set, so results are identical to embedding in line.
"""
from __future__ import annotations

import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable, Iterator

from .types import Submap, SubmapFeatures


class EmbedAhead:
    """``submit(submap)``; ``ready()`` yields the submaps whose features are done, in order; ``drain()`` waits.

    ``background=False`` embeds in ``submit`` (in line). At most ``max_pending`` submaps wait: ``ready()``
    blocks on the oldest beyond that, so memory and latency stay bounded.
    """

    def __init__(self, embed: Callable[[Submap], SubmapFeatures], background: bool = True, max_pending: int = 4):
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.embed, self.max_pending = embed, max_pending
        self.time_s = 0.0  # total embedding time (in the worker thread when background)
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="embed") if background else None
        self._pending: deque[tuple[Submap, Future | None]] = deque()

    def _timed(self, submap: Submap) -> SubmapFeatures:
        t0 = time.perf_counter()
        features = self.embed(submap)
        self.time_s += time.perf_counter() - t0
        return features

    def submit(self, submap: Submap) -> None:
        if self._pool is None:
            if submap.features is None:
                submap.features = self._timed(submap)
            self._pending.append((submap, None))
        else:
            self._pending.append((submap, None if submap.features is not None
                                  else self._pool.submit(self._timed, submap)))

    def _pop(self) -> Submap:
        submap, fut = self._pending.popleft()
        if fut is not None:
            submap.features = fut.result()  # re-raises the worker's exception here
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
            if fut is not None and fut.done() and fut.exception() is None:
                submap.features = fut.result()
            elif fut is not None:
                fut.cancel()
            out.append(submap)
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
