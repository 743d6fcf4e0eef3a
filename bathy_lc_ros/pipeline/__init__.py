"""Pipeline stage: the offline runner (bag -> submaps -> detection -> pose graph -> output bag, offline.py) and the
network in a worker process that overlaps the next submap's work (embed_ahead.py, embed_worker.py)."""
from .offline import OfflinePipeline, PipelineResult, default_embedder

__all__ = ["OfflinePipeline", "PipelineResult", "default_embedder"]
