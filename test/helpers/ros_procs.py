"""Process helpers for the ROS tests: start installed nodes / the listener, read JSON lines, stop cleanly."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LIB = ROOT / "install" / "bathy_lc_ros" / "lib" / "bathy_lc_ros"
PARAMS = ROOT / "launch_scripts" / "params" / "default.yaml"
HELPERS = Path(__file__).resolve().parent


class Proc:
    """A subprocess whose output goes to a log file (never a full pipe)."""

    def __init__(self, name: str, cmd: list[str], env: dict, log_dir: Path):
        self.name, self.cmd = name, cmd
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w")
        self.p = subprocess.Popen(cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT)

    def log(self, tail: int = 4000) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()[-tail:]

    def alive(self) -> bool:
        return self.p.poll() is None

    def stop(self, timeout: float = 30.0) -> int:
        """SIGINT (what Ctrl-C and ros2 launch send), then wait; SIGKILL only as a last resort."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self._log.close()
        return self.p.returncode


def node(name: str, env: dict, log_dir: Path, *ros_args: str) -> Proc:
    """An installed executable, exactly what `ros2 run bathy_lc_ros <name>` starts."""
    return Proc(name, [str(LIB / name), "--ros-args", "--params-file", str(PARAMS), *ros_args], env, log_dir)


class Listener(Proc):
    """test/helpers/ros_slam_listener.py, its JSON lines collected by a thread."""

    def __init__(self, env: dict, log_dir: Path, timeout_s: float = 600.0):
        self.name = "listener"
        self.lines: list[dict] = []
        self._lock = threading.Lock()
        self.log_path = log_dir / "listener.err"
        self._log = open(self.log_path, "w")
        self.p = subprocess.Popen([sys.executable, str(HELPERS / "ros_slam_listener.py"), str(timeout_s)], env=env,
                                  stdout=subprocess.PIPE, stderr=self._log, text=True)
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            if line.startswith("{"):
                with self._lock:
                    self.lines.append(json.loads(line))

    def of(self, topic: str) -> list[dict]:
        with self._lock:
            return [d for d in self.lines if d["topic"] == topic]

    def diagnostics(self, node_name: str) -> dict:
        """The newest /diagnostics values of ``node_name``."""
        with self._lock:
            for d in reversed(self.lines):
                if d["topic"] == "diagnostics" and d["name"].startswith(f"{node_name}:"):
                    return d["values"]
        return {}

    def wait(self, cond, timeout: float, procs=(), period: float = 0.5) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            dead = [p.name for p in procs if not p.alive()]
            if dead:
                raise AssertionError(f"{dead} exited early:\n" + "\n".join(p.log() for p in procs if not p.alive()))
            time.sleep(period)
        return cond()
