"""Reference fingerprints of simulated terrain and missions, compared with a tolerance instead of a hash.

Bit-exact hashes of the simulator's output differ between CPUs (measured: the same commit and pinned numpy / scipy
give other bits on an AMD EPYC than on the machine that made the hashes), so "the presets give the same missions as
before" is checked on samples of every array at float32 resolution. Regenerate only for a deliberate change:
``python test/helpers/sim_reference.py`` (writes test/data/sim_reference.json).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

PATH = Path(__file__).resolve().parents[1] / "data" / "sim_reference.json"
SAMPLES = 48


def fingerprint(a) -> dict:
    """Shape, mean, std and SAMPLES evenly spaced values of an array (flattened)."""
    x = np.asarray(a, dtype=float).ravel()
    idx = np.linspace(0, len(x) - 1, min(SAMPLES, len(x))).astype(np.int64) if len(x) else np.zeros(0, np.int64)
    return {"shape": list(np.shape(a)), "mean": float(x.mean()) if len(x) else 0.0,
            "std": float(x.std()) if len(x) else 0.0, "samples": x[idx].tolist()}


def assert_matches(got: dict, want: dict, atol: float, what: str) -> None:
    assert got["shape"] == want["shape"], f"{what}: shape {got['shape']} != {want['shape']}"
    np.testing.assert_allclose(got["samples"], want["samples"], atol=atol, rtol=0, err_msg=what)
    np.testing.assert_allclose([got["mean"], got["std"]], [want["mean"], want["std"]], atol=atol, rtol=0,
                               err_msg=what)


def reference() -> dict:
    return json.loads(PATH.read_text())


def tiny_terrain():
    from bathy_lc_ros.sim.presets import get_preset
    from bathy_lc_ros.sim.terrain import generate_terrain
    return generate_terrain(get_preset("tiny").terrain, (-60.0, 240.0, -40.0, 160.0), np.random.default_rng(11))


def family_terrain(fam: str):
    from bathy_lc_ros.config.sim import TerrainConfig
    from bathy_lc_ros.sim.terrain import generate_terrain
    cfg = TerrainConfig(families=(fam,), ploughmark_density_per_km2=100.0, ridge_density_per_km2=30.0)
    return generate_terrain(cfg, (0.0, 300.0, 0.0, 200.0), np.random.default_rng(5))


def tiny_mission():
    from bathy_lc_ros.sim.mission import simulate_mission
    from bathy_lc_ros.sim.presets import apply_overrides, get_preset
    mini = {"survey": {"num_lines": 2, "line_length_m": 250.0}, "mbes": {"num_beams": 64}}
    return simulate_mission(apply_overrides(get_preset("tiny"), mini), 7)


def mission_fingerprint(m) -> dict:
    return {"terrain": fingerprint(m.terrain.heights), "gt": fingerprint(m.gt.poses[:, :3, 3]),
            "dr": fingerprint(m.dr.poses[:, :3, 3]), "stamps": [int(m.ping_stamps_ns[0]), int(m.ping_stamps_ns[-1]),
                                                                 len(m.ping_stamps_ns)],
            "points": fingerprint(np.concatenate([p.points for p in m.pings]))}


def generate() -> dict:
    from bathy_lc_ros.config.sim import TERRAIN_FAMILIES
    t = tiny_terrain()
    out = {"tiny_terrain": {"heights": fingerprint(t.heights), "backscatter": fingerprint(t.backscatter)},
           "families": {}, "tiny_mission": mission_fingerprint(tiny_mission())}
    for fam in ("fractal", "lineations", "ploughmarks", "sandwaves", "ridges", "boulders", "plain"):
        assert fam in TERRAIN_FAMILIES
        f = family_terrain(fam)
        out["families"][fam] = {"heights": fingerprint(f.heights), "backscatter": fingerprint(f.backscatter)}
    return out


if __name__ == "__main__":
    PATH.write_text(json.dumps(generate(), indent=1) + "\n")
    print(f"wrote {PATH}")
