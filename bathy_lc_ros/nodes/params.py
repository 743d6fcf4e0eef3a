"""Node parameters: the typed :class:`~bathy_lc_ros.config.pipeline.PipelineConfig` plus the ROS-only ``ros.*``.

Dotted names, defaults, help text and ranges all come from ``bathy_lc_ros/config``; :func:`declare_parameters`
declares them on a node and reads them back through the typed config (a bad value names its dotted key).
"""
from __future__ import annotations

import array
import dataclasses
import typing
from dataclasses import dataclass
from typing import Any

from ..config.base import describe, flatten, from_dict, param, unflatten
from ..config.pipeline import PipelineConfig


@dataclass(frozen=True)
class RosConfig:
    """ROS-only settings of the nodes (queues, waits, periods); not used by `bathy-lc process`."""

    dr_window_s: float = param(120.0, min=1.0, help="DR buffer window: odometry and pings arriving older than the "
                               "newest DR sample minus this are dropped as stale (queued pings keep their DR)")
    max_future_s: float = param(30.0, min=0.0, help="drop pings/odometry stamped more than this ahead of their "
                                "stream's newest stamp (unless the next message confirms the jump) or of the wall "
                                "clock (not checked against a simulated clock)")
    sensor_qos_depth: int = param(1000, min=1, help="KEEP_LAST depth of the ping and odometry subscriptions")
    ping_queue: int = param(5000, min=1, help="pings waiting for DR to cover their stamp (oldest dropped beyond)")
    max_ping_points: int = param(1_000_000, min=1, help="drop pings that claim more points than this")
    tf_static_wait_s: float = param(2.0, min=0.0, help="after the first ping, wait this long (wall time) for "
                                    "/tf_static before using frames.sonar_extrinsic")
    flush_idle_s: float = param(10.0, min=0.0, help="no ping and no DR for this long (wall time): finish the "
                                "pending submaps as at the end of a bag (0 = never)")
    reorder_window: int = param(100, min=1, help="submaps held while waiting for a missing id (then it is skipped)")
    reorder_timeout_s: float = param(5.0, min=0.0, help="wait this long (wall time) for a missing submap id")
    travel_wait_s: float = param(10.0, min=0.0, help="wait this long (wall time) for DR to cover a submap stamp when "
                                 "the Submap message has no travelled distance (then estimate it from centres)")
    closure_wait: int = param(1000, min=1, help="loop closures waiting for their submaps (oldest dropped beyond)")
    path_stride_s: float = param(1.0, min=0.0, help="/slam/path: one DR pose per this many seconds (+ every "
                                 "submap centre), like `bathy-lc process`")
    path_period_s: float = param(1.0, min=0.0, help="publish /slam/path, /slam/submap_poses and map->odom at most "
                                 "this often (wall time; always after the last update)")
    diagnostics_period_s: float = param(1.0, min=0.05, help="/diagnostics period (wall time)")
    log_throttle_s: float = param(5.0, min=0.0, help="log each kind of bad message at most this often")
    shutdown_timeout_s: float = param(4.0, min=0.0, help="on SIGINT/SIGTERM: at most this long (wall time) to "
                                      "finish what a node holds (the builder's partial submaps, the detector's "
                                      "queued submaps, the back-end's last estimate) and see it acknowledged; what "
                                      "is left is reported (ros2 launch escalates to SIGTERM after 5 s)")


@dataclass(frozen=True)
class NodeParams:
    """Everything a node reads from its parameters."""

    pipeline: PipelineConfig
    ros: RosConfig


def _field_meta(cls: type, dotted: str) -> dict:
    hints = typing.get_type_hints(cls)
    head, _, rest = dotted.partition(".")
    f = {f.name: f for f in dataclasses.fields(cls)}[head]
    return _field_meta(hints[head], rest) if rest else dict(f.metadata)


def constraint_text(cls: type, dotted: str) -> str:
    meta = _field_meta(cls, dotted)
    parts = []
    if meta.get("min") is not None:
        parts.append(f">= {meta['min']}")
    if meta.get("max") is not None:
        parts.append(f"<= {meta['max']}")
    if meta.get("choices") is not None:
        parts.append("one of " + ", ".join(map(str, meta["choices"])))
    return "; ".join(parts)


def parameter_specs() -> list[tuple[str, Any, str, str]]:
    """(dotted name, default, help, constraints) of every node parameter, PipelineConfig first."""
    out = []
    for cls, prefix in ((PipelineConfig, ""), (RosConfig, "ros.")):
        helps = describe(cls)
        for key, value in flatten(from_dict(cls, {})).items():
            out.append((prefix + key, value, helps.get(key, ""), constraint_text(cls, key)))
    return out


def _from_ros(value: Any) -> Any:
    if isinstance(value, array.array):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return list(value)
    return value


def declare_parameters(node) -> NodeParams:
    """Declare every parameter (typed default, description, range) on ``node`` and read them back.

    Declared read-only with dynamic typing: ROS accepts any override type (so ``100`` for a float works) and
    the typed config validates it — a bad value raises :class:`ConfigError` naming the dotted key.
    """
    from rcl_interfaces.msg import ParameterDescriptor

    values: dict[str, dict[str, Any]] = {"": {}, "ros.": {}}
    for name, default, help_text, constraints in parameter_specs():
        desc = ParameterDescriptor(name=name, description=help_text, additional_constraints=constraints,
                                   read_only=True, dynamic_typing=True)
        node.declare_parameter(name, default, desc)
        prefix = "ros." if name.startswith("ros.") else ""
        value = _from_ros(node.get_parameter(name).value)
        if value is None and isinstance(default, (list, tuple)) and not default:
            value = []  # an empty list default is declared untyped: not set = empty
        values[prefix][name[len(prefix):]] = value
    pipeline = from_dict(PipelineConfig, unflatten(values[""]))
    ros = from_dict(RosConfig, unflatten(values["ros."]), prefix="ros")
    return NodeParams(pipeline, ros)
