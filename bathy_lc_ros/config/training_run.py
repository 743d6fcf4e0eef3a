"""A whole training run: which simulated missions make the data, and the learning config."""
from dataclasses import dataclass

from .base import ConfigError, param
from .learning import LearningConfig


@dataclass(frozen=True)
class TrainingRunConfig:
    missions: tuple[str, ...] = param(
        ("demo:1001:fractal,lineations", "demo:1002:ploughmarks,ridges", "demo:1003:boulders,fractal,ridges",
         "demo:1004:lineations,ploughmarks,boulders", "demo:1005:fractal,ridges,plain"),
        help="training missions as PRESET:SEED:TERRAIN (terrain as for `simulate --terrain`); keep them disjoint "
             "from evaluation seeds (evaluation uses seeds < 1000)")
    learning: LearningConfig = param(factory=LearningConfig, help="network, training and per-mission dataset")

    def check(self) -> None:
        for m in self.missions:
            parts = m.split(":", 2)
            if len(parts) < 2 or not parts[1].isdigit():
                raise ConfigError(f"missions: '{m}' is not PRESET:SEED[:TERRAIN]")
