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


@dataclass(frozen=True)
class Band:
    lo: float = param(1.0)
    hi: float = param(2.0)
    relative: bool = param(True, help="check() names the key relative to the section, else with its own name")

    def check(self) -> None:
        if self.lo > self.hi:
            raise ConfigError(f"{'' if self.relative else 'band.'}lo: {self.lo} > hi {self.hi}")


@dataclass(frozen=True)
class Deep:
    middle: Outer = param(factory=Outer)
    band: Band = param(factory=Band)


@dataclass(frozen=True)
class Deepest:
    deep: Deep = param(factory=Deep)


@pytest.mark.parametrize("relative", [True, False])
def test_cross_field_check_names_the_full_key_at_any_depth(relative):
    with pytest.raises(ConfigError, match=r"^band\.lo: 3\.0 > hi"):
        from_dict(Deep, {"band": {"lo": 3, "relative": relative}})
    with pytest.raises(ConfigError, match=r"^deep\.band\.lo: 3\.0 > hi"):
        from_dict(Deepest, {"deep": {"band": {"lo": 3, "relative": relative}}})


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
