"""What a viewer draws (Foxglove, rviz2): loop-closure markers and the corrected map cloud, as pure functions.

Used by `bathy-lc process` (written to the output bag) and the back-end node (published live), so both show the
same thing. No rclpy: the messages are rosbags typestore objects (``io.messages``); nodes publish their CDR bytes.

- :func:`closure_marker_array`: ``visualization_msgs/MarkerArray``, one LINE_LIST marker per closure the back-end
  was offered (namespace ``loop_closures``) between the two submap centres in ``map``, coloured by the
  back-end's verdict (:func:`verdict`), ``text`` = ``"<source> -> <target>: <status>"``; with ``viz.labels`` a
  TEXT_VIEW_FACING label at the middle of every closure not in the graph (namespace ``loop_closure_reasons``).
  The array is the full state: it starts with a DELETEALL marker, ids are stable per (source, target) pair.
- :func:`map_mosaic`: every submap (reduced in its own frame by :func:`reduce_submap`) through its optimised
  pose, voxel-downsampled to ``viz.cloud_voxel_m`` (the voxel doubles until at most ``viz.cloud_max_points``
  remain); :func:`map_cloud_msg` packs it as ``sensor_msgs/PointCloud2`` (float32 x y z).
"""
from __future__ import annotations

from typing import Mapping, NamedTuple

import numpy as np

from ..config.viz import VizConfig

MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
NS_LINES, NS_LABELS = "loop_closures", "loop_closure_reasons"
# verdict -> RGBA: in the graph; in the back-end's pool but held out (may still come in); rejected for good
COLOURS = {"kept": (0.1, 0.8, 0.2, 1.0), "held": (1.0, 0.6, 0.0, 1.0), "rejected": (0.9, 0.1, 0.1, 1.0)}
HELD_STATES = ("pcm_inconsistent", "inconsistent_with_graph")
LINE_LIST, TEXT_VIEW_FACING, ADD, DELETEALL = 5, 9, 0, 3


def verdict(status: str) -> str:
    """``PoseGraph.closure_status()`` value → ``kept``, ``held`` (pooled, held out: PCM or the gate) or
    ``rejected`` (removed, e.g. ``removed:map_inconsistent``, or refused: unknown_submap, bad_pose, ...)."""
    if status == "kept":
        return "kept"
    return "held" if status in HELD_STATES else "rejected"


class ClosureLine(NamedTuple):
    source_id: int
    target_id: int
    status: str  # PoseGraph.closure_status() value
    start: np.ndarray  # (3,) source submap centre in map
    end: np.ndarray  # (3,) target submap centre in map

    @property
    def verdict(self) -> str:
        return verdict(self.status)


def closure_lines(status: Mapping[tuple[int, int], str], poses_map: Mapping[int, np.ndarray]) -> list[ClosureLine]:
    """One line per (source, target) of ``status`` whose two submaps have a pose, sorted by pair."""
    out = []
    for (s, t), st in sorted(status.items()):
        if s in poses_map and t in poses_map:
            out.append(ClosureLine(int(s), int(t), str(st), np.asarray(poses_map[s], float)[:3, 3].copy(),
                                   np.asarray(poses_map[t], float)[:3, 3].copy()))
    return out


def marker_id(source_id: int, target_id: int) -> int:
    """A stable int32 id per pair: triangular numbering (unique for ids < 65536), wrapped beyond."""
    a, b = max(source_id, target_id), min(source_id, target_id)
    return int((a * (a - 1) // 2 + b) % 2**31)


def closure_marker_array(lines: list[ClosureLine], stamp_ns: int, frame_id: str, cfg: VizConfig | None = None):
    """The MarkerArray (typestore object) of ``lines``; see the module docstring."""
    from ..io import messages as M

    cfg = cfg or VizConfig()
    T = M.typestore().types
    Marker, Point, Color = T["visualization_msgs/msg/Marker"], T["geometry_msgs/msg/Point"], T["std_msgs/msg/ColorRGBA"]
    Vector3, Duration = T["geometry_msgs/msg/Vector3"], T["builtin_interfaces/msg/Duration"]
    Image, MeshFile = T["sensor_msgs/msg/CompressedImage"], T["visualization_msgs/msg/MeshFile"]
    hdr = M.header(stamp_ns, frame_id)

    def marker(ns, mid, mtype, action, pose_T, scale, colour, points=(), text=""):
        return Marker(header=hdr, ns=ns, id=int(mid), type=mtype, action=action, pose=M.pose_msg(pose_T),
                      scale=Vector3(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
                      color=Color(r=colour[0], g=colour[1], b=colour[2], a=colour[3]),
                      lifetime=Duration(sec=0, nanosec=0), frame_locked=False,
                      points=[Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points],
                      colors=[], texture_resource="", texture=Image(header=M.header(0, ""), format="",
                                                                    data=np.zeros(0, np.uint8)),
                      uv_coordinates=[], text=text, mesh_resource="",
                      mesh_file=MeshFile(filename="", data=np.zeros(0, np.uint8)), mesh_use_embedded_materials=False)

    eye = np.eye(4)
    out = [marker("", 0, LINE_LIST, DELETEALL, eye, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0, 0.0))]
    for ln in lines:
        colour = COLOURS[ln.verdict]
        text = f"{ln.source_id} -> {ln.target_id}: {ln.status}"
        mid = marker_id(ln.source_id, ln.target_id)
        out.append(marker(NS_LINES, mid, LINE_LIST, ADD, eye, (cfg.line_width_m, 0.0, 0.0), colour,
                          (ln.start, ln.end), text))
        if cfg.labels and ln.verdict != "kept":
            at = eye.copy()
            at[:3, 3] = 0.5 * (ln.start + ln.end) + [0.0, 0.0, 3.0 * cfg.line_width_m]
            out.append(marker(NS_LABELS, mid, TEXT_VIEW_FACING, ADD, at, (0.0, 0.0, 4.0 * cfg.line_width_m), colour,
                              text=text))
    return T[MARKER_ARRAY](markers=out)


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """The centroid of the points in each ``voxel_m`` cube (float64, ordered by voxel)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return pts
    k = np.floor(pts / float(voxel_m)).astype(np.int64)
    k -= k.min(axis=0)
    span = k.max(axis=0) + 1
    key = (k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2]
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    out = np.empty((len(counts), 3))
    for c in range(3):
        out[:, c] = np.bincount(inv, weights=pts[:, c], minlength=len(counts)) / counts
    return out


def reduce_submap(points: np.ndarray, cfg: VizConfig | None = None) -> np.ndarray:
    """A submap's points (its own frame) voxel-downsampled for the mosaic (float32); what the back-end keeps."""
    cfg = cfg or VizConfig()
    return voxel_downsample(points, cfg.cloud_voxel_m).astype(np.float32)


def map_mosaic(clouds: Mapping[int, np.ndarray], poses_map: Mapping[int, np.ndarray],
               cfg: VizConfig | None = None) -> tuple[np.ndarray, float]:
    """The corrected mosaic: ``clouds`` (submap id → points in the submap frame, from :func:`reduce_submap`)
    through ``poses_map`` (id → T_map_submap), voxel-downsampled; → (points (N, 3) float32 in map, voxel used).
    Submaps without a pose are left out. At most ``cfg.cloud_max_points`` points: the voxel doubles until they fit."""
    cfg = cfg or VizConfig()
    parts = []
    for i in sorted(clouds):
        if i in poses_map and len(clouds[i]):
            T = np.asarray(poses_map[i], dtype=np.float64)
            parts.append(np.asarray(clouds[i], dtype=np.float64) @ T[:3, :3].T + T[:3, 3])
    if not parts:
        return np.zeros((0, 3), np.float32), float(cfg.cloud_voxel_m)
    allpts = np.concatenate(parts)
    voxel = float(cfg.cloud_voxel_m)
    out = voxel_downsample(allpts, voxel)
    while len(out) > cfg.cloud_max_points:
        voxel *= 2.0
        out = voxel_downsample(out, voxel)
    return out.astype(np.float32), voxel


def map_cloud_msg(points: np.ndarray, stamp_ns: int, frame_id: str):
    """sensor_msgs/PointCloud2 (typestore object) of the mosaic, float32 x y z in ``frame_id``."""
    from ..io import messages as M

    return M.xyz_cloud(stamp_ns, frame_id, np.asarray(points, dtype=np.float32).reshape(-1, 3))


def write_viz(writer, cfg, graph, submap_clouds: Mapping[int, np.ndarray], stamp_ns: int, *, cloud: bool) -> None:
    """`bathy-lc process`: write /loop_closures/markers (and with ``cloud`` /slam/map_cloud) for the graph now.

    ``cfg``: the PipelineConfig; ``graph``: the PoseGraph; ``submap_clouds``: id → :func:`reduce_submap` output."""
    if writer is None:
        return
    poses = graph.optimized_poses()
    if not poses:
        return
    frame = cfg.frames.map
    lines = closure_lines(graph.closure_status(), {**graph.prior_poses(), **poses})  # closures onto prior maps too
    writer.write(cfg.topics.closure_markers, stamp_ns, closure_marker_array(lines, stamp_ns, frame, cfg.viz),
                 MARKER_ARRAY)
    if cloud:
        pts, _ = map_mosaic(submap_clouds, poses, cfg.viz)
        writer.write(cfg.topics.map_cloud, stamp_ns, map_cloud_msg(pts, stamp_ns, frame), POINTCLOUD2)
