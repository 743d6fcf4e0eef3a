"""A whole training run: which simulated missions make the data, and the learning config."""
from dataclasses import dataclass

from .base import ConfigError, param
from .learning import LearningConfig
from ..sim.randomize import RandomizationConfig


@dataclass(frozen=True)
class TrainingRunConfig:
    missions: tuple[str, ...] = param(
        ("demo:1001:fractal,lineations", "demo:1002:ploughmarks,ridges", "demo:1003:boulders,fractal,ridges",
         "demo:1004:lineations,ploughmarks,boulders", "demo:1005:fractal,ridges,plain"),
        help="training missions as PRESET:SEED:TERRAIN (terrain as for `simulate --terrain`); keep them disjoint "
             "from evaluation seeds (evaluation uses seeds < 1000)")
    heldout_missions: tuple[str, ...] = param(
        (), help="missions (same form) whose validation pairs are evaluated every epoch and reported by name, "
                 "never trained on nor used to pick the best epoch: hold whole terrain families out here")
    randomize: RandomizationConfig = param(factory=RandomizationConfig,
                                           help="domain randomisation of every mission (training and held out)")
    learning: LearningConfig = param(factory=LearningConfig, help="network, training and per-mission dataset")

    def check(self) -> None:
        for key in ("missions", "heldout_missions"):
            for m in getattr(self, key):
                parts = m.split(":", 2)
                if len(parts) < 2 or not parts[1].isdigit():
                    raise ConfigError(f"{key}: '{m}' is not PRESET:SEED[:TERRAIN]")
