"""What the paper protocol records: one outcome per method and pair, and the whole result."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .pairs import TestSet


@dataclass
class PairOutcome:
    method: str
    pair: int
    positive: bool
    score: float
    detected: bool | None  # None: the method does not detect (dr)
    status: str = ""  # registration status
    rms_dr: float = float("nan")
    rms_coarse: float = float("nan")
    rms_fine: float = float("nan")
    rms_gt: float = float("nan")  # with the TRUE relative pose: the metric's floor (sampling, noise)
    err_dr: tuple[float, float] = (float("nan"), float("nan"))  # (m, deg) vs GT
    err_coarse: tuple[float, float] = (float("nan"), float("nan"))
    err_fine: tuple[float, float] = (float("nan"), float("nan"))
    gicp_converged: bool | None = None
    time_features_s: float = 0.0  # both clouds' features (each computed once; charged to every pair)
    time_detect_s: float = 0.0
    time_coarse_s: float = 0.0
    time_gicp_s: float = 0.0
    verify_status: str = ""  # the online detector's verdict on a detected pair ('closure' or why not); '' = none
    err_verified: tuple[float, float] = (float("nan"), float("nan"))  # the verified closure's (m, deg) vs GT
    time_verify_s: float = 0.0

    @property
    def verified(self) -> bool:
        return self.verify_status == "closure"

    @property
    def registered(self) -> bool:
        """GICP ran and the registered clouds overlap (consistency defined)."""
        return bool(np.isfinite(self.rms_fine))


@dataclass
class PaperResult:
    test_set: TestSet
    outcomes: dict[str, list[PairOutcome]]
    feature_time_s: dict[str, dict[int, float]]
    summary: dict
    bow_info: dict = field(default_factory=dict)
