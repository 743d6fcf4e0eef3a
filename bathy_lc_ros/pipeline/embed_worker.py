"""The embedding worker process: ``python -m bathy_lc_ros.pipeline.embed_worker`` serves SubmapEmbedder over its
stdin/stdout.

Protocol (pickle frames, private to :class:`EmbedWorker`): first ``kwargs`` for SubmapEmbedder, answered with
``("ok", None)`` or ``("error", exc)``; then one ``Submap`` per request, answered in order with
``("ok", (SubmapFeatures, seconds))`` or ``("error", exc)``. EOF on stdin ends it. A plain subprocess rather than
multiprocessing: nothing of the caller's ``__main__`` is re-imported, and the caller need not guard it.
"""
from __future__ import annotations

import os
import pickle
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from concurrent.futures import Future


class EmbedWorkerError(RuntimeError):
    """The worker process died or answered something unexpected."""


def serve() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent decides
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # stdout carries the protocol only

    def reply(status, value) -> None:
        try:
            pickle.dump((status, value), out)
        except BrokenPipeError:
            raise
        except Exception as exc:  # noqa: BLE001 - an unpicklable exception: send its text
            pickle.dump(("error", EmbedWorkerError(f"{type(value).__name__}: {value} ({exc})")), out)
        out.flush()

    try:
        return _serve(inp, reply)
    except BrokenPipeError:  # the parent is gone (killed): nobody to answer, nothing to report or flush
        os._exit(0)


_EOF = object()


def _read_ahead(inp) -> queue.SimpleQueue:
    """Requests read by a thread as they arrive: the parent's write of a submap (~0.2 MB, more than a pipe holds)
    then never waits for the embedding before it (measured on `tiny`: 5.9 s of 57 blocked in the parent's
    pickle.dump). The parent bounds what is in flight (EmbedAhead.max_pending)."""
    requests: queue.SimpleQueue = queue.SimpleQueue()

    def pump() -> None:
        while True:
            try:
                requests.put(pickle.load(inp))
            except EOFError:
                break
            except Exception as exc:  # noqa: BLE001 - a garbled frame: answered as an error, then the end
                requests.put(EmbedWorkerError(f"unreadable request: {exc}"))
                break
        requests.put(_EOF)

    threading.Thread(target=pump, name="embed-worker-requests", daemon=True).start()
    return requests


def _serve(inp, reply) -> int:
    try:
        kwargs = pickle.load(inp)
        from ..learning.embed import SubmapEmbedder
        embed = SubmapEmbedder(**kwargs)
    except EOFError:
        return 0
    except Exception as exc:  # noqa: BLE001 - reported to the parent
        reply("error", exc)
        return 1
    reply("ok", None)
    requests = _read_ahead(inp)
    while True:
        submap = requests.get()
        if submap is _EOF:
            return 0
        if isinstance(submap, EmbedWorkerError):
            reply("error", submap)
            continue
        try:
            t0 = time.perf_counter()
            features = embed(submap)
        except Exception as exc:  # noqa: BLE001
            reply("error", exc)
            continue
        reply("ok", (features, time.perf_counter() - t0))


class EmbedWorker:
    """Parent side: ``submit(submap) -> Future[(SubmapFeatures, seconds)]``; answers arrive in order."""

    def __init__(self, embedder_kwargs: dict):
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)  # the same imports as this process
        self._proc = subprocess.Popen([sys.executable, "-m", "bathy_lc_ros.pipeline.embed_worker"],
                                      stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, env=env)
        self._futures: deque[Future] = deque()
        self._lock = threading.Lock()
        self._ready = Future()
        self._futures.append(self._ready)
        self._send(embedder_kwargs)
        self._reader = threading.Thread(target=self._read, name="embed-worker-reader", daemon=True)
        self._reader.start()

    def _send(self, obj) -> None:
        try:
            pickle.dump(obj, self._proc.stdin)
            self._proc.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise EmbedWorkerError(f"embedding worker exited (code {self._proc.poll()})") from exc

    def _read(self) -> None:
        while True:
            try:
                status, value = pickle.load(self._proc.stdout)
            except Exception:  # noqa: BLE001 - EOF or garbage: the worker is gone
                err = EmbedWorkerError(f"embedding worker exited (code {self._proc.wait()})")
                with self._lock:
                    while self._futures:
                        self._futures.popleft().set_exception(err)
                return
            with self._lock:
                fut = self._futures.popleft()
            if status == "ok":
                fut.set_result(value)
            else:
                fut.set_exception(value)

    def wait_ready(self) -> None:
        """Block until the network is loaded; re-raise its error (e.g. bad weights) here."""
        self._ready.result()

    def submit(self, submap) -> Future:
        fut = Future()
        with self._lock:
            self._futures.append(fut)
        self._send(submap)
        return fut

    def close(self) -> None:
        if self._proc.poll() is None:
            try:
                self._proc.stdin.close()
            except OSError:
                pass
            try:
                self._proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._reader.join(timeout=5)


if __name__ == "__main__":
    sys.exit(serve())
