"""The whole front-end + back-end configuration: one object shared by the CLI, the nodes and the YAML."""
from dataclasses import dataclass

from .backend import BackendConfig
from .base import param
from .detection import DetectionConfig
from .drift import DriftConfig
from .inputs import InputConfig
from .prior_map import PriorMapConfig
from .submaps import SubmapConfig
from .topics import FramesConfig, TopicsConfig
from .viz import VizConfig


@dataclass(frozen=True)
class EmbeddingConfig:
    weights: str = param("", help="safetensors weights file; empty = the shipped default weights")
    device: str = param("cpu", choices=("cpu", "cuda"), help="torch device for the network")
    num_threads: int = param(1, min=1, help="torch CPU threads (1 is fastest on a loaded 2-core machine: FPS is a serial loop)")
    worker: str = param("process", choices=("process", "thread", "none"), help="`process`: embed each submap in "
                        "the background while the next pings are read (a 2nd core; identical results): a worker "
                        "process (an injected embed callable runs in a thread instead), a thread, or none")
    num_workers: int = param(1, min=1, max=16, help="worker processes when worker is `process` (they take the "
                             "submaps in turn)")


@dataclass(frozen=True)
class PipelineConfig:
    topics: TopicsConfig = param(factory=TopicsConfig)
    frames: FramesConfig = param(factory=FramesConfig)
    input: InputConfig = param(factory=InputConfig)
    submaps: SubmapConfig = param(factory=SubmapConfig)
    embedding: EmbeddingConfig = param(factory=EmbeddingConfig)
    drift: DriftConfig = param(factory=DriftConfig)
    detection: DetectionConfig = param(factory=DetectionConfig)
    backend: BackendConfig = param(factory=BackendConfig)
    viz: VizConfig = param(factory=VizConfig)
    prior_map: PriorMapConfig = param(factory=PriorMapConfig)


def load_pipeline_config(path=None) -> PipelineConfig:
    """PipelineConfig from YAML: plain sections, or a ROS params file (``/**: ros__parameters: ...``)."""
    from .base import from_dict, read_yaml
    if path is None:
        return PipelineConfig()
    data = read_yaml(path)
    if isinstance(data, dict) and len(data) == 1:
        (only,) = data.values()
        if isinstance(only, dict) and "ros__parameters" in only:
            data = only["ros__parameters"]
            data = {k: v for k, v in data.items() if k != "use_sim_time"}
    return from_dict(PipelineConfig, data)


def ros_params_yaml(cfg: PipelineConfig | None = None) -> str:
    """The ROS 2 parameter file for all nodes (``launch_scripts/params/default.yaml``)."""
    import yaml

    from .base import to_dict
    body = {"/**": {"ros__parameters": to_dict(cfg or PipelineConfig())}}
    head = ("# Parameters of every bathy_lc_ros node (and `bathy-lc process --config`).\n"
            "# Generated from bathy_lc_ros/config (the one place for defaults): scripts/gen_params.py\n")
    return head + yaml.safe_dump(body, sort_keys=False)
