"""Config machinery: strict keys, ranges, YAML round trip, ROS-param flattening."""
from dataclasses import dataclass

import pytest

from bathy_lc_ros.config.base import (ConfigError, dump_yaml, flatten, from_dict, load_yaml, param, to_dict,
                                      unflatten)


@dataclass(frozen=True)
class Inner:
    radius_m: float = param(100.0, help="cylinder radius", min=1.0)
    mode: str = param("a", choices=("a", "b"))


@dataclass(frozen=True)
class Outer:
    count: int = param(3, min=0, max=10)
    inner: Inner = param(factory=Inner)
    pair: tuple[float, float] = param((0.4, 0.8))


def test_defaults_and_override():
    cfg = from_dict(Outer, {"count": 5, "inner": {"radius_m": 50}})
    assert cfg.count == 5 and cfg.inner.radius_m == 50.0 and cfg.inner.mode == "a"
    assert isinstance(cfg.inner.radius_m, float)


@pytest.mark.parametrize("data, key", [
    ({"cont": 1}, "cont"),
    ({"inner": {"radius": 1}}, "inner.radius"),
    ({"count": 11}, "count"),
    ({"count": 2.5}, "count"),
    ({"inner": {"radius_m": 0.5}}, "inner.radius_m"),
    ({"inner": {"mode": "c"}}, "inner.mode"),
    ({"pair": [1.0]}, "pair"),
    ({"count": True}, "count"),
])
def test_bad_values_name_the_key(data, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        from_dict(Outer, data)


def test_yaml_round_trip_and_flatten(tmp_path):
    cfg = from_dict(Outer, {"count": 7, "inner": {"mode": "b"}})
    path = dump_yaml(cfg, tmp_path / "c.yaml")
    assert load_yaml(Outer, path) == cfg
    flat = flatten(cfg)
    assert flat["inner.radius_m"] == 100.0 and flat["pair"] == [0.4, 0.8]
    assert from_dict(Outer, unflatten(flat)) == cfg
    assert to_dict(cfg)["inner"]["mode"] == "b"


def test_missing_or_invalid_yaml_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_yaml(Outer, tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("count: [1,\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_yaml(Outer, bad)
