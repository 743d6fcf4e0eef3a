"""Shared test set-up: ROS discovery on localhost only, a private ROS domain, seeded RNGs."""
import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# in-process ROS: a domain of its own per run, and per pytest-xdist worker (gw0, gw1, ...) within a run
_worker = os.environ.get("PYTEST_XDIST_WORKER")
_domain = (100 + os.getppid() % 25 * 4 + min(int(_worker[2:]), 3)) if _worker else (100 + os.getpid() % 100)
os.environ.setdefault("ROS_DOMAIN_ID", str(_domain))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return ROOT


def ros_env(domain_id: int) -> dict:
    """Environment for a subprocess that starts ROS: localhost discovery and its own domain."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["PYTHONUNBUFFERED"] = "1"
    return env
