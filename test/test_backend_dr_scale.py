"""The back-end's learned DR quality (backend.dr_scale_learning) on synthetic squares with ground truth (seeded)."""
from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.backend import PoseGraph
from bathy_lc_ros.config.backend import BackendConfig
from bathy_lc_ros.config.drift import DriftConfig
from bathy_lc_ros.config.prior_map import PriorMapConfig
from bathy_lc_ros.ingest.prior_map import prior_id
from bathy_lc_ros.types import Submap

from test_backend import NS, PER_LAP, SPACING, ate, as_array, closure, simulate

LEARN = BackendConfig()  # dr_scale_learning is on by default
MODEL = BackendConfig(dr_scale_learning=False)


def good_dr_square(seed: int, laps: int = 4):
    """A navigation-grade DR (about 0.02x the default drift model) on the square of test_backend."""
    s, T_true, T_dr = simulate(seed=seed, laps=laps, bias_deg_per_m=0.0002, rw_deg=0.001, scale=0.0002)
    return s, T_true, T_dr, np.arange(0, len(s), SPACING)


def closures_with_errors(sq, seed: int, sigma_m: float = 0.6, shift_m: float = 0.0):
    """Every other submap of a lap onto the one a lap before, with errors drawn from the covariance they carry
    (sigma_m in x and y), plus a systematic shift_m along x (one error seen by many closures)."""
    s, T_true, _, idx = sq
    rng = np.random.default_rng(seed + 100)
    cov = np.diag([sigma_m ** 2] * 2 + [0.05 ** 2] + [np.radians(0.2) ** 2] * 3)
    out = {}
    for k in range(PER_LAP, len(idx), 2):
        i, j = idx[k], idx[k - PER_LAP]
        e = rng.multivariate_normal(np.zeros(6), cov)
        e[0] += shift_m
        T = geo.inv(T_true[j]) @ T_true[i] @ geo.make_T(geo.so3_exp(e[3:]), e[:3])
        out[k] = closure(k, k - PER_LAP, T, cov, stamps=(int(i) * NS, int(j) * NS))
    return out


def run(sq, closures, cfg: BackendConfig | None = None, drift: DriftConfig | None = None,
        prior: list | None = None) -> PoseGraph:
    """The square's submaps and closures in order; ``prior``: a fixed prior map (Submaps) added first."""
    s, _, T_dr, idx = sq
    pg = PoseGraph(cfg, drift)
    if prior:
        pg.add_prior_map(prior, PriorMapConfig(poses="fixed"))
    for k, i in enumerate(idx):
        pg.add_submap(k, int(i) * NS, T_dr[i], travelled_m=float(s[i]))
        if k in closures:
            pg.add_loop_closure(closures[k])
    return pg


@pytest.mark.parametrize("seed,shift_m", [(1, 0.0), (2, 0.5)])
def test_closures_a_metre_off_no_longer_bend_a_dr_better_than_them(seed, shift_m):
    """DR far better than the drift model, closures ~0.6 m off: with the model's loose DR (its whole random walk in
    the DR factors, and the DR bias free under priors as loose) the map ends worse than DR; with the learned scale
    it ends within 0.2 m of DR. (The default's DR factors carry a tenth of the walk, backend.dr_residual_fraction:
    within 0.2 m of DR here without learning.)"""
    sq = good_dr_square(seed)
    lcs = closures_with_errors(sq, seed, shift_m=shift_m)
    T_true, T_dr, idx = sq[1], sq[2], sq[3]
    ate_dr = ate(T_dr[idx], T_true[idx])
    default = run(sq, lcs, replace(MODEL, dr_residual_fraction=1.0))
    learned = run(sq, lcs, replace(LEARN, dr_residual_fraction=1.0))
    assert ate(as_array(run(sq, lcs, MODEL).optimized_poses()), T_true[idx]) < ate_dr + 0.2
    ate_model = ate(as_array(default.optimized_poses()), T_true[idx])
    ate_learned = ate(as_array(learned.optimized_poses()), T_true[idx])
    assert ate_model > ate_dr + 0.2  # the failure it fixes (0.92-2.40 m vs DR 0.61-0.71 m)
    assert ate_learned < ate_dr + 0.2
    assert ate_learned < ate_model
    st = learned.stats["dr_scale"]
    assert st["walk"] == st["bias"] == pytest.approx(0.1)  # at the floor: this DR is ~0.02x the model
    assert st["evidence"] < 3.0 and 1 <= st["rebuilds"] <= 4
    assert learned.stats["closures_accepted"] == default.stats["closures_accepted"] == len(lcs)


@pytest.mark.parametrize("with_prior_map", [False, True])
def test_rebuilt_graph_is_the_graph_of_the_scaled_drift_model(with_prior_map):
    """Independent reference: after the rebuild, the factors in force are those of a graph built from the start
    with the drift model and the DR bias priors times the learned k (batch LM on both agrees to 1 mm), and iSAM2's
    estimate is that optimum; a fixed prior map's factors before this mission's stay as they were."""
    sq = good_dr_square(3, laps=3)
    lcs = closures_with_errors(sq, 3)
    prior = [Submap(prior_id(0, i), 1000 + i, geo.make_T(t=[5000.0 + 25.0 * i, 0.0, 0.0]), 0, 0, np.zeros((10, 3)),
                    0.0) for i in range(8)] if with_prior_map else None
    learned = run(sq, lcs, LEARN, prior=prior)
    st = learned.stats["dr_scale"]
    kw, kb = st["walk"], st["bias"]
    assert kw < 0.5 and kb < 0.5 and st["rebuilds"] >= 1
    d, b = DriftConfig(), MODEL
    drift_k = dataclasses.replace(d, horizontal_fraction=d.horizontal_fraction * kw, yaw_deg=d.yaw_deg * kw)
    backend_k = dataclasses.replace(b, dr_bias_scale_sigma=b.dr_bias_scale_sigma * kb,
                                    dr_bias_course_sigma_deg=b.dr_bias_course_sigma_deg * kb,
                                    dr_bias_drift_sigma_mps=b.dr_bias_drift_sigma_mps * kb)
    ref = run(sq, lcs, backend_k, drift_k, prior=prior)
    assert learned.closure_status() == ref.closure_status()
    if prior:
        assert learned._base.size() == ref._base.size()
        for sm in prior:
            assert np.allclose(learned.prior_poses()[sm.id], sm.T_odom_submap, atol=1e-3)
    A, B = as_array(learned.batch_optimize()), as_array(ref.batch_optimize())
    assert np.abs(A[:, :3, 3] - B[:, :3, 3]).max() < 1e-3
    assert np.abs(as_array(learned.optimized_poses())[:, :3, 3] - A[:, :3, 3]).max() < 0.01


def test_off_and_capped_at_the_model():
    """Off: no dr_scale in the stats. On, with a DR far worse than its model (a 20 deg/km gyro drift) and exact
    closures: the closures show it (evidence far above 3), the model stays, nothing is rebuilt."""
    assert BackendConfig().dr_scale_learning
    sq = good_dr_square(1, laps=2)
    assert run(sq, {}).stats["dr_scale"] == {"walk": 1.0, "bias": 1.0, "learned": [1.0, 1.0], "evidence": None,
                                           "rebuilds": 0}  # no closures: nothing learned
    assert "dr_scale" not in run(sq, closures_with_errors(sq, 1), MODEL).stats
    s, T_true, T_dr = simulate(seed=4, laps=2, bias_deg_per_m=0.02, rw_deg=0.05, scale=0.01)
    idx = np.arange(0, len(s), SPACING)
    poor = (s, T_true, T_dr, idx)
    exact = {k: closure(k, k - PER_LAP, geo.inv(T_true[idx[k - PER_LAP]]) @ T_true[idx[k]],
                        stamps=(int(idx[k]) * NS, int(idx[k - PER_LAP]) * NS)) for k in range(PER_LAP, len(idx), 2)}
    pg = run(poor, exact, LEARN)
    st = pg.stats["dr_scale"]
    assert st["evidence"] > 100.0 and (st["walk"], st["bias"], st["rebuilds"]) == (1.0, 1.0, 0)
