"""Bad weight files: corrupted, from another architecture, or a pickle disguised as .safetensors.

Every case must raise :class:`WeightsError` naming the file (one line), through ``load_model``, the
``SubmapEmbedder`` the pipeline uses, and ``bathy-lc process --weights``; a pickle must never be unpickled: its
``__reduce__`` payload would create a marker file, which must not exist afterwards (and pickle.load(s) /
torch.load are never even called).
"""
from __future__ import annotations

import json
import os
import pickle
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from bathy_lc_ros.config.learning import ModelConfig
from bathy_lc_ros.learning.embed import SubmapEmbedder
from bathy_lc_ros.learning.model import BathyNet
from bathy_lc_ros.learning.weights import FORMAT, WeightsError, load_model, save_weights, sidecar_path

ROOT = Path(__file__).resolve().parents[1]
SMALL = ModelConfig(num_points=1024, num_keypoints=128)


class Payload:
    """Unpickling this creates ``marker`` (a harmless stand-in for arbitrary code execution)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture
def good(tmp_path):
    torch.manual_seed(0)
    return save_weights(BathyNet(SMALL), tmp_path / "good.safetensors")


@pytest.fixture
def no_unpickling(monkeypatch):
    calls = []

    def trap(name):
        def f(*a, **k):
            calls.append(name)
            raise AssertionError(f"{name} called while loading weights")
        return f
    for mod, name in ((pickle, "load"), (pickle, "loads"), (torch, "load")):
        monkeypatch.setattr(mod, name, trap(f"{mod.__name__}.{name}"))
    yield calls
    assert not calls, calls


def assert_weights_error(path: Path, *, match: str | None = None, model_cfg=None):
    for load in (lambda: load_model(path, model_cfg), lambda: SubmapEmbedder(weights_path=path, model_cfg=model_cfg)):
        with pytest.raises(WeightsError) as ei:
            load()
        msg = str(ei.value)
        assert str(path.with_suffix("")) in msg and "\n" not in msg, msg  # names the file or its sidecar
        if match:
            assert match in msg, msg


# ------------------------------------------------------------------------------------------------ corrupted
def corruptions(good: Path, d: Path) -> dict[str, Path]:
    raw = good.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    rng = np.random.default_rng(0)
    out = {
        "empty": b"",
        "five_bytes": raw[:5],
        "random_bytes": rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(),
        "half": raw[: len(raw) // 2],
        "header_only": raw[: 8 + n],
        "last_byte_missing": raw[:-1],
        "header_length_past_eof": struct.pack("<Q", len(raw) * 2) + raw[8:],
        "header_not_json": raw[:8] + b"{" + b"\xff" * (n - 1) + raw[8 + n:],
        "header_json_wrong_offsets": raw[:8] + raw[8:8 + n].replace(b'"data_offsets":[0,', b'"data_offsets":[9,', 1)
        + raw[8 + n:],
        "zeros": b"\x00" * len(raw),
    }
    paths = {}
    for name, data in out.items():
        p = d / f"{name}.safetensors"
        p.write_bytes(data)
        paths[name] = p
    return paths


def test_corrupted_files(good, tmp_path, no_unpickling):
    for name, path in corruptions(good, tmp_path).items():
        assert_weights_error(path)


def test_missing_file_is_a_weights_error(tmp_path):
    assert_weights_error(tmp_path / "nope.safetensors", match="not found")


# ------------------------------------------------------------------------------------------ other architecture
def test_other_widths_rejected_when_the_code_expects_its_own(tmp_path, good):
    wide = ModelConfig(num_points=1024, num_keypoints=128, sa1_mlp=(48, 48), chi_mlp=(32, 64))
    torch.manual_seed(1)
    path = save_weights(BathyNet(wide), tmp_path / "wide.safetensors")
    assert_weights_error(path, model_cfg=SMALL, match="shape")
    # without model_cfg the file's own (different) config is used: that is allowed and builds that network
    model, _ = load_model(path)
    assert model.cfg.chi_mlp == (32, 64)


def _with_state(tmp_path, name, state, side: dict | None):
    path = tmp_path / f"{name}.safetensors"
    meta = {"bathy_lc_sidecar": json.dumps(side)} if side is not None else None
    save_file(state, str(path), metadata=meta)
    return path


def test_missing_extra_keys_and_foreign_sidecars(tmp_path, good):
    state = {k: v.contiguous() for k, v in BathyNet(SMALL).state_dict().items()}
    side = json.loads(sidecar_path(good).read_text())
    missing = dict(state)
    gone = sorted(missing)[3]
    del missing[gone]
    assert_weights_error(_with_state(tmp_path, "missing", missing, side), match=f"missing key '{gone}'")
    extra = dict(state, **{"head.extra.weight": torch.zeros(3)})
    assert_weights_error(_with_state(tmp_path, "extra", extra, side), match="unexpected key 'head.extra.weight'")
    assert_weights_error(_with_state(tmp_path, "foreign_format", state, {**side, "format": "other.Net/v3"}),
                         match="format")
    bad_cfg = {**side, "model_config": {**side["model_config"], "num_layers": 7}}
    assert_weights_error(_with_state(tmp_path, "bad_cfg", state, bad_cfg), match="num_layers")
    assert_weights_error(_with_state(tmp_path, "no_sidecar", state, None), match="no embedded model config")
    p = _with_state(tmp_path, "json_sidecar_broken", state, side)
    sidecar_path(p).write_text("{not json")
    assert_weights_error(p, match="not valid JSON")
    assert FORMAT in sidecar_path(good).read_text()


# ------------------------------------------------------------------------------------------------- pickles
def pickles(tmp_path: Path, marker: Path) -> dict[str, Path]:
    out = {}
    for proto in range(0, pickle.HIGHEST_PROTOCOL + 1):
        out[f"pickle_p{proto}"] = pickle.dumps({"phi.weight": Payload(marker)}, protocol=proto)
    paths = {name: tmp_path / f"{name}.safetensors" for name in out}
    for name, data in out.items():
        paths[name].write_bytes(data)
    torch.save({"state_dict": Payload(marker)}, tmp_path / "torch_save.safetensors")
    torch.save({"state_dict": Payload(marker)}, tmp_path / "torch_save_legacy.safetensors",
               _use_new_zipfile_serialization=False)
    paths["torch_save"] = tmp_path / "torch_save.safetensors"
    paths["torch_save_legacy"] = tmp_path / "torch_save_legacy.safetensors"
    # a polyglot: a plausible safetensors length + JSON header, then a pickle where tensor bytes would be
    body = pickle.dumps(Payload(marker), protocol=2)
    hdr = json.dumps({"x": {"dtype": "U8", "shape": [len(body)], "data_offsets": [0, len(body)]}}).encode()
    (tmp_path / "polyglot.safetensors").write_bytes(struct.pack("<Q", len(hdr)) + hdr + body)
    paths["polyglot"] = tmp_path / "polyglot.safetensors"
    return paths


def test_pickles_are_refused_without_running_them(tmp_path, good, no_unpickling):
    marker = tmp_path / "PWNED"  # test_payload_is_live shows the payload does create it when unpickled
    for name, path in pickles(tmp_path, marker).items():
        # a genuine sidecar next to it must not make any difference
        sidecar_path(path).write_text(sidecar_path(good).read_text())
        assert_weights_error(path)
        assert not marker.exists(), f"{name}: the pickle payload ran"


def test_payload_is_live(tmp_path):
    """Control: the same payload does execute when unpickled, so the test above would notice."""
    marker = tmp_path / "PWNED"
    pickle.loads(pickle.dumps(Payload(marker)))
    assert marker.exists()


def test_process_refuses_a_pickle_given_as_weights(tmp_path, tmp_path_factory):
    from test_faults_bags import simulated_bag

    marker = tmp_path / "PWNED"
    evil = tmp_path / "weights.safetensors"
    torch.save({"state_dict": Payload(marker)}, evil)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    # the bag is checked first, then the embedding worker loads the weights (before the output bag is opened)
    bag = simulated_bag(tmp_path_factory, "two_lines_revisit", 3, num_lines=2, line_length_m=300.0,
                        num_revisit_lines=1)
    p = subprocess.run([sys.executable, "-m", "bathy_lc_ros.cli", "process", str(bag), "--output",
                        str(tmp_path / "out"), "--weights", str(evil), "--no-progress"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr[-2000:]
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "pickle" in lines[0] and str(evil) in lines[0], lines
    assert not marker.exists() and not (tmp_path / "out").exists()
