"""Model weights on disk: ``<name>.safetensors`` (tensors only) + ``<name>.json`` sidecar (ModelConfig + metadata).

Never pickle: loading parses a JSON header and raw tensor bytes, it cannot execute code. The sidecar is also
embedded in the safetensors metadata, so a lone ``.safetensors`` file still loads.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any, NamedTuple

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from ..config.base import ConfigError, from_dict, to_dict
from ..config.learning import ModelConfig

FORMAT = "bathy_lc_ros.learning.BathyNet/v1"
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "default_weights.safetensors"


class WeightsError(ValueError):
    """A weights file is missing, corrupted, not safetensors, or from another architecture."""


class WeightsNotFoundError(WeightsError, FileNotFoundError):
    pass


class LoadedWeights(NamedTuple):
    state_dict: dict[str, torch.Tensor]
    model_cfg: ModelConfig
    metadata: dict[str, Any]


def sidecar_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


def save_weights(model: torch.nn.Module, path: str | Path, metadata: dict[str, Any] | None = None) -> Path:
    """Write model.state_dict() + sidecar. ``model.cfg`` must be its ModelConfig. Returns the path."""
    path = Path(path)
    if path.suffix != ".safetensors":
        raise ValueError(f"weights path must end in .safetensors, got {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    side = {"format": FORMAT, "model_config": to_dict(model.cfg), "metadata": metadata or {},
            "tensors": {k: list(v.shape) for k, v in state.items()}}
    text = json.dumps(side, indent=1, sort_keys=True)
    tmp = path.with_suffix(".tmp")
    save_file(state, str(tmp), metadata={"bathy_lc_sidecar": text})
    tmp.replace(path)
    sidecar_path(path).write_text(text + "\n")
    return path


def _sniff(path: Path) -> None:
    """Reject pickles / torch.save zips / garbage before handing the file to safetensors."""
    with path.open("rb") as f:
        head = f.read(9)
    size = path.stat().st_size
    if head[:2] in (b"\x80\x02", b"\x80\x03", b"\x80\x04", b"\x80\x05") or head[:4] == b"PK\x03\x04":
        raise WeightsError(f"{path} is a pickle / torch.save file, not safetensors; refusing to load it "
                           "(pickles can execute code). Convert it with save_weights().")
    if len(head) < 9:
        raise WeightsError(f"{path} is corrupted: {size} bytes is too short for a safetensors file")
    (n,) = struct.unpack("<Q", head[:8])
    if n > size - 8 or head[8:9] != b"{":
        raise WeightsError(f"{path} is corrupted or not a safetensors file (bad header)")


def load_weights_file(path: str | Path) -> LoadedWeights:
    """Read tensors + ModelConfig + metadata (no model built)."""
    path = Path(path)
    if not path.is_file():
        raise WeightsNotFoundError(f"weights file not found: {path} (train a model or pass weights_path)")
    _sniff(path)
    try:
        state = load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise WeightsError(f"{path} is corrupted: {exc}") from None
    side_p = sidecar_path(path)
    if side_p.is_file():
        text, src = side_p.read_text(), side_p
    else:
        from safetensors import safe_open
        with safe_open(str(path), framework="pt") as f:
            text, src = (f.metadata() or {}).get("bathy_lc_sidecar"), path
        if text is None:
            raise WeightsError(f"{path}: no sidecar {side_p.name} and no embedded model config")
    try:
        side = json.loads(text)
    except json.JSONDecodeError as exc:
        raise WeightsError(f"{src}: sidecar is not valid JSON: {exc}") from None
    if not isinstance(side, dict) or side.get("format") != FORMAT:
        raise WeightsError(f"{src}: format {side.get('format') if isinstance(side, dict) else side!r} is not "
                           f"{FORMAT} (weights of another architecture?)")
    try:
        cfg = from_dict(ModelConfig, side.get("model_config", {}), prefix="model_config")
    except ConfigError as exc:
        raise WeightsError(f"{src}: model config does not fit this code: {exc}") from None
    return LoadedWeights(state, cfg, side.get("metadata", {}))


def check_state_dict(model: torch.nn.Module, state: dict[str, torch.Tensor], source: str = "weights") -> None:
    """Raise WeightsError naming the first missing / unexpected / mis-shaped key."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    extra = sorted(set(state) - set(own))
    if missing:
        raise WeightsError(f"{source}: missing key '{missing[0]}' ({len(missing)} missing) — another architecture?")
    if extra:
        raise WeightsError(f"{source}: unexpected key '{extra[0]}' ({len(extra)} unexpected) — another architecture?")
    for k, v in own.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise WeightsError(f"{source}: key '{k}' has shape {tuple(state[k].shape)}, the model expects "
                               f"{tuple(v.shape)} — another architecture?")


def load_model(path: str | Path, model_cfg: ModelConfig | None = None, device: str | torch.device = "cpu"):
    """Build BathyNet from the file's config (or ``model_cfg``, which must fit the tensors) → (model, metadata)."""
    from .model import BathyNet

    lw = load_weights_file(path)
    model = BathyNet(model_cfg or lw.model_cfg)
    check_state_dict(model, lw.state_dict, str(path))
    model.load_state_dict(lw.state_dict)
    return model.to(device), lw.metadata
