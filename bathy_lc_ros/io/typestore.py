"""The rosbags typestore: ROS 2 Jazzy types + this project's messages, registered from msg_defs/*.msg."""
from __future__ import annotations

import functools
import os
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

MSG_PACKAGE = "bathy_lc_msgs"
SUBMAP = f"{MSG_PACKAGE}/msg/Submap"
LOOP_CLOSURE = f"{MSG_PACKAGE}/msg/LoopClosure"
SUBMAP_FEATURES = f"{MSG_PACKAGE}/msg/SubmapFeatures"


def msg_dir() -> Path:
    """Where the .msg files live: the source tree's msg_defs/msg, else the installed share/bathy_lc_msgs/msg."""
    src = Path(__file__).resolve().parents[2] / "msg_defs" / "msg"
    if src.is_dir():
        return src
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        cand = Path(prefix) / "share" / MSG_PACKAGE / "msg"
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"cannot find the {MSG_PACKAGE} .msg files (looked in {src} and AMENT_PREFIX_PATH)")


@functools.lru_cache(maxsize=1)
def typestore():
    """Jazzy typestore with bathy_lc_msgs registered (cached)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted(msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"{MSG_PACKAGE}/msg/{f.stem}"))
    store.register(types)
    return store


def serialize(msg, msgtype: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msgtype))


def deserialize(raw: bytes, msgtype: str):
    return typestore().deserialize_cdr(raw, msgtype)
