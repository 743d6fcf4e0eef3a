#!/usr/bin/env python3
"""Regenerate launch_scripts/params/default.yaml from the typed config (defaults live in bathy_lc_ros/config)."""
from pathlib import Path

from bathy_lc_ros.config.pipeline import ros_params_yaml

out = Path(__file__).resolve().parents[1] / "launch_scripts" / "params" / "default.yaml"
out.write_text(ros_params_yaml())
print(f"wrote {out}")
