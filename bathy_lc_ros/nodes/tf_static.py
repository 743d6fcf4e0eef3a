"""The /tf_static transforms a node has received, chained into base → frame transforms."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..io import messages as M
from .validation import BadMessage, check_quaternion


class TfStaticCache:
    """child frame → (parent, T_parent_child) from /tf_static; ``chain(base, frame)`` → T_base_frame or None."""

    def __init__(self):
        self.edges: dict[str, tuple[str, np.ndarray]] = {}
        self.received = 0

    def add(self, msg: Any) -> int:
        """Add a decoded TFMessage; bad transforms raise BadMessage after the good ones are stored."""
        self.received += 1
        bad = None
        for tf in msg.transforms:
            try:
                r = tf.transform.rotation
                check_quaternion(r, f"/tf_static {tf.header.frame_id}->{tf.child_frame_id}")
                tr = tf.transform.translation
                if not np.all(np.isfinite([tr.x, tr.y, tr.z])):
                    raise BadMessage("nan_pose", f"/tf_static {tf.child_frame_id}: non-finite translation")
                if not tf.child_frame_id or not tf.header.frame_id:
                    raise BadMessage("wrong_frame", "/tf_static transform with an empty frame name")
            except BadMessage as exc:
                bad = bad or exc
                continue
            self.edges[tf.child_frame_id] = (tf.header.frame_id, M.T_from_transform_msg(tf.transform))
        if bad is not None:
            raise bad
        return len(msg.transforms)

    def chain(self, base: str, frame: str) -> np.ndarray | None:
        T, f, hops = np.eye(4), frame, 0
        while f in self.edges and f != base and hops < 16:
            parent, T_pc = self.edges[f]
            T, f, hops = T_pc @ T, parent, hops + 1
        return T if f == base else None
