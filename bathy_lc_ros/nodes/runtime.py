"""How a node runs: its worker thread, and the rclpy init / spin / shutdown of a node process."""
from __future__ import annotations

import threading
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


def spin_node(node_factory: Callable[[], Any], args=None, executor_factory=None) -> int:
    """The ros2/examples main(): init, build, spin; Ctrl-C / external shutdown end cleanly; ConfigError → 2."""
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    rc = 0
    try:
        node = node_factory()
        if executor_factory is None:
            rclpy.spin(node)
        else:
            ex = executor_factory()
            ex.add_node(node)
            ex.spin()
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
    out: list[type[BaseException]] = [FileNotFoundError]
    try:
        from ..learning.weights import WeightsError

        out.append(WeightsError)
    except ImportError:
        pass
    return tuple(out)
