"""The core library must never import rclpy (only bathy_lc_ros.nodes may)."""
import pkgutil
import subprocess
import sys

import bathy_lc_ros


def core_modules():
    for info in pkgutil.walk_packages(bathy_lc_ros.__path__, "bathy_lc_ros."):
        if not info.name.startswith("bathy_lc_ros.nodes") and not info.name.endswith("__main__"):
            yield info.name


def test_importing_every_core_module_does_not_import_rclpy(repo_root):
    mods = sorted(core_modules())
    assert "bathy_lc_ros.io.bags" in mods and "bathy_lc_ros.cli" in mods
    code = ("import sys, importlib\n"
            f"for m in {mods!r}: importlib.import_module(m)\n"
            "bad = [m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.')]\n"
            "print('RCLPY' if bad else 'CLEAN')\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=repo_root, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("CLEAN")


def test_the_check_itself_detects_rclpy(repo_root):
    out = subprocess.run([sys.executable, "-c", "import rclpy, sys; print('rclpy' in sys.modules)"],
                         capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "True"
