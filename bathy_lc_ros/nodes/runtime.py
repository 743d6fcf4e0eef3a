"""How a node runs: its worker thread, and the rclpy init / spin / shutdown of a node process."""
from __future__ import annotations

import threading
import time
from typing import Any, Callable

from ..config.base import ConfigError


class Worker:
    """One background thread running ``fn()`` when kicked (and every ``idle_s``), so callbacks never block."""

    def __init__(self, name: str, fn: Callable[[], None], on_error: Callable[[BaseException], None],
                 idle_s: float = 0.2):
        self._fn, self._on_error, self._idle_s = fn, on_error, idle_s
        self._cv = threading.Condition()
        self._kicked = False
        self._stop = False
        self.busy = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> "Worker":
        self._thread.start()
        return self

    def kick(self) -> None:
        with self._cv:
            self._kicked = True
            self._cv.notify()

    @property
    def stopping(self) -> bool:
        return self._stop

    def stop(self, timeout: float = 30.0) -> bool:
        """Ask the thread to stop after the current item and wait for it → False if it is still running."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while True:
            with self._cv:
                if not self._kicked and not self._stop:
                    self._cv.wait(self._idle_s)
                if self._stop:
                    return
                self._kicked = False
            self.busy = True
            try:
                self._fn()
            except Exception as exc:  # never let the worker die silently: report, keep going
                self._on_error(exc)
            finally:
                self.busy = False


class StopSignals:
    """SIGINT / SIGTERM → ``stop`` (the node finishes what it holds, see :func:`finish_nodes`); a second one →
    ``hurry`` (skip the remaining waits). Replaces rclpy's handlers, which shut the context down at once, so a
    node could publish nothing more."""

    def __init__(self):
        self.stop = threading.Event()
        self.hurry = threading.Event()

    def install(self) -> "StopSignals":
        import signal

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, signum, frame) -> None:
        (self.hurry if self.stop.is_set() else self.stop).set()


UPSTREAM_QUIET_S = 1.5  # at shutdown, a node whose input comes from another node (flushing too) waits this long
# without a new message before it calls its input complete (bounded by ros.shutdown_timeout_s)


class Finish:
    """What a node's ``finish(fin)`` gets at shutdown: ``spin(timeout)`` takes in messages still arriving (one
    executor turn), ``deadline`` (monotonic) ends the work, ``hurry`` is set by a second signal."""

    def __init__(self, spin: Callable[[float], None], deadline: float, hurry: threading.Event):
        self._spin, self.deadline, self.hurry = spin, deadline, hurry

    @property
    def left(self) -> float:
        return 0.0 if self.hurry.is_set() else max(0.0, self.deadline - time.monotonic())

    def spin(self, timeout: float = 0.05) -> None:
        try:
            self._spin(min(timeout, self.left))
        except Exception:  # a context shut down from outside: nothing more arrives
            pass

    def spin_until(self, done: Callable[[], bool], activity: Callable[[], Any], quiet_s: float = 0.5) -> bool:
        """Spin until ``done()`` holds and ``activity()`` (e.g. a received-messages count) has not changed for
        ``quiet_s`` → True, or until the deadline → False."""
        last, since = activity(), time.monotonic()
        while self.left > 0:
            self.spin(0.05)
            now_act = activity()
            if now_act != last:
                last, since = now_act, time.monotonic()
            elif done() and time.monotonic() - since >= quiet_s:
                return True
        return done()

    def wait_acked(self, publishers) -> bool:
        """Wait (until the deadline) for every subscriber to acknowledge what ``publishers`` sent → all acked."""
        from rclpy.duration import Duration

        ok = True
        for pub in publishers:
            if pub is None:
                continue
            try:
                ok &= bool(pub.wait_for_all_acked(Duration(nanoseconds=int(self.left * 1e9))))
            except Exception:
                ok = False
        return ok


def finish_nodes(executor, nodes, signals: StopSignals, log=None) -> None:
    """Call ``node.finish(Finish)`` of each node in order (pipeline order: builder, detector, back-end), each
    with its own ``ros.shutdown_timeout_s``; an error is logged, the next node still finishes."""
    for node in nodes:
        finish = getattr(node, "finish", None)
        if finish is None:
            continue
        budget = float(getattr(getattr(node, "ros", None), "shutdown_timeout_s", 4.0))
        fin = Finish(lambda t: executor.spin_once(timeout_sec=t), time.monotonic() + budget, signals.hurry)
        try:
            finish(fin)
        except Exception as exc:  # never let one node's shutdown stop the others'
            try:
                node.get_logger().error(f"shutdown: {type(exc).__name__}: {exc}")
            except Exception:
                pass


def spin_until_stopped(executor, signals: StopSignals) -> None:
    import rclpy

    while not signals.stop.is_set() and rclpy.ok():
        executor.spin_once(timeout_sec=0.1)


def spin_node(node_factory: Callable[[], Any], args=None, executor_factory=None) -> int:
    """The ros2/examples main(): init, build, spin; SIGINT / SIGTERM: the node finishes what it holds
    (``finish``), then stops; external shutdown ends cleanly; ConfigError → 2."""
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = StopSignals().install()
    node = None
    rc = 0
    try:
        node = node_factory()
        executor = executor_factory() if executor_factory is not None else SingleThreadedExecutor()
        executor.add_node(node)
        spin_until_stopped(executor, signals)
        if rclpy.ok():
            finish_nodes(executor, [node], signals)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        print(f"error: bad parameter: {exc}", file=sys.stderr)
        rc = 2
    except user_errors() as exc:
        print(f"error: {exc}", file=sys.stderr)
        rc = 2
    finally:
        quiet_signals()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


def quiet_signals() -> None:
    """Shutting down: a second SIGINT/SIGTERM (e.g. from a launcher) must not reach rclpy's handler, whose
    guard condition is being destroyed (that crashes); ignore further signals while cleaning up."""
    import signal

    from rclpy.signals import uninstall_signal_handlers

    try:
        uninstall_signal_handlers()
    except Exception:
        pass
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except (ValueError, OSError):  # not the main thread
            pass


def user_errors() -> tuple[type[BaseException], ...]:
    """Errors a node process reports in one line (exit 2) instead of a traceback."""
    from ..io.bags import BagError  # e.g. a prior map that is missing or not an output bag

    out: list[type[BaseException]] = [FileNotFoundError, BagError]
    try:
        from ..learning.weights import WeightsError

        out.append(WeightsError)
    except ImportError:
        pass
    return tuple(out)
