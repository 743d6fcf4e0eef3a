"""Small simulated missions shared by the fault tests (cached for the pytest session) and bag editing."""
from __future__ import annotations

from pathlib import Path

# `bathy-lc simulate --preset tiny --config` overrides: tiny's first two lines and its revisit line (45 submaps,
# half of tiny's 85), for the tests that run the whole pipeline (and a repeat survey onto its output) on 2 cores
SHORT_TINY_YAML = """survey:
  num_lines: 2
"""


def short_tiny_args(directory: Path) -> list[str]:
    """``--preset tiny --config <SHORT_TINY_YAML written in directory>`` for `bathy-lc simulate`."""
    path = Path(directory) / "short_tiny.yaml"
    path.write_text(SHORT_TINY_YAML)
    return ["--preset", "tiny", "--config", str(path)]


def mission_config(**survey):
    """The cut-down `tiny` configuration (2 Hz odometry, 128 beams) with ``survey`` overrides."""
    from bathy_lc_ros.sim.presets import get_preset, replace_section

    return replace_section(get_preset("tiny"), survey=dict(odom_rate_hz=2.0, **survey),
                           mbes=dict(num_beams=128, intensity=False))


def simulated_bag(tmp_path_factory, name: str, seed: int, **survey) -> Path:
    """A cut-down `tiny` mission (:func:`mission_config`), cached under the session's base temp."""
    from bathy_lc_ros.sim.mission import simulate_mission, write_mission_bag

    path = tmp_path_factory.getbasetemp() / "faults_missions" / name
    if not (path / "metadata.yaml").is_file():
        write_mission_bag(simulate_mission(mission_config(**survey), seed), path, figure=False)
    return path


def two_lines(tmp_path_factory) -> Path:
    """2 x 300 m lines + a crossing line (seed 3)."""
    return simulated_bag(tmp_path_factory, "two_lines_revisit", 3, num_lines=2, line_length_m=300.0,
                         num_revisit_lines=1)


def rewritten_copy(src: Path, dst: Path, edit=None, drop=None) -> Path:
    """Copy a bag message by message; ``edit(topic, msg)`` changes a deserialized message in place (it may return
    a new log stamp); ``drop(topic, msg)`` True leaves the message out."""
    from bathy_lc_ros.io.bags import BagReader, BagWriter
    from bathy_lc_ros.io.typestore import typestore

    ts = typestore()
    with BagReader(src) as r, BagWriter(dst) as w:
        for topic, typ, stamp, raw in r.raw_messages():
            msg = ts.deserialize_cdr(raw, typ)
            if drop is not None and drop(topic, msg):
                continue
            new = edit(topic, msg) if edit is not None else None
            w.write(topic, stamp if new is None else new, msg, typ)
    return dst
