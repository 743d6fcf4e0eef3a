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


# the longest files first (serial seconds measured at 4cb7beb, 2 cores): with `make test`'s two xdist workers
# (--dist loadfile, files handed out in this order) neither is left alone with a long file at the end
LONGEST_FIRST = ("test_e2e_ros.py", "test_process.py", "test_backend_robust.py", "test_output_safety.py",
                 "test_backend_dr_scale.py", "test_backend.py", "test_eval_any_bag.py", "test_faults_bags.py",
                 "test_nodes_replay.py", "test_nodes_shutdown.py", "test_embed_ahead.py", "test_faults_signals.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the others keep their order
