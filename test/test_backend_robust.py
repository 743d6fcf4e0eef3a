"""Closure selection in the back-end: pairwise consistency maximisation (PCM) and the gate against the estimate,
against ground truth (seeded)."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.backend import PoseGraph
from bathy_lc_ros.backend.pcm import ConsistencyPool, PoolEntry, bits, cycle_mahalanobis2, max_weight_clique, members
from bathy_lc_ros.config.backend import BackendConfig
from bathy_lc_ros.config.base import ConfigError, from_dict
from bathy_lc_ros.config.drift import DriftConfig
from bathy_lc_ros.verification.drift import DriftModel, DriftTrack, chi2_threshold
from test_backend import CLOSURE_COV, NS, PER_LAP, SPACING, _max_shift, as_array, ate, closure, simulate

CHI2 = chi2_threshold(6, 0.999)


# ------------------------------------------------------------------ a group of wrong closures that agree
# DR with a 3 % speed scale error: ~24 m along-track error per 800 m lap, the order of a sand-wave wavelength, so a
# closure shifted by one wavelength (45 m) is as plausible to DR as the right one. The drift model is set to match.
SCALE, DRIFT = 0.03, DriftConfig(horizontal_fraction=0.02)
WRONG = [(k, k - PER_LAP - 1) for k in (34, 35, 36, 37)]  # lap 2 -> lap 1, one straight side, all +45 m along-track
REGION_END = 45  # the correct closures of the wrong group's area: sources 32 .. 45


@pytest.fixture(scope="module")
def scaled_sim():
    s, T_true, T_dr = simulate(scale=SCALE)
    return s, T_true, T_dr, np.arange(0, len(s), SPACING)


def _lc(sim, src, tgt, shift=0.0):
    _, T_true, _, idx = sim
    i, j = idx[src], idx[tgt]
    T = geo.inv(T_true[j]) @ T_true[i] @ geo.make_T(t=[shift, 0.0, 0.0])
    return closure(src, tgt, T, stamps=(int(i) * NS, int(j) * NS))


def run_wrong_group(sim, cfg=None, order=None):
    """Correct closures k -> k - 32 (k >= 32) as their submaps arrive; ``order``: None (no wrong closures),
    "wrong_first" (the wrong group at submap 37, the first closures of the mission; the area's correct closures
    only at submap 45) or "wrong_after" (the wrong group at submap 50, after the area's correct closures)."""
    s, _, T_dr, idx = sim
    pg, pending = PoseGraph(cfg, DRIFT), {}
    for k, i in enumerate(idx):
        pg.add_submap(k, int(i) * NS, T_dr[i], travelled_m=float(s[i]))
        if k >= PER_LAP:
            at = REGION_END if order == "wrong_first" and k <= REGION_END else k
            pending.setdefault(at, []).append(_lc(sim, k, k - PER_LAP))
        if (order == "wrong_first" and k == WRONG[-1][0]) or (order == "wrong_after" and k == 50):
            pending.setdefault(k, [])[:0] = [_lc(sim, a, b, 45.0) for a, b in WRONG]
        for lc in pending.pop(k, []):
            pg.add_loop_closure(lc)
    assert not pending
    return pg


@pytest.fixture(scope="module")
def correct_only(scaled_sim):
    return run_wrong_group(scaled_sim)


@pytest.mark.parametrize("cfg", [{}, {"gate": False}], ids=["defaults", "pcm_only"])
@pytest.mark.parametrize("order", ["wrong_first", "wrong_after"])
def test_wrong_group_rejected_in_either_order(scaled_sim, correct_only, order, cfg):
    _, T_true, T_dr, idx = scaled_sim
    pg = run_wrong_group(scaled_sim, BackendConfig(**cfg), order)
    status = pg.closure_status()
    ate_dr = ate(T_dr[idx], T_true[idx])
    ate_ref = ate(as_array(correct_only.optimized_poses()), T_true[idx])
    ate_pg = ate(as_array(pg.optimized_poses()), T_true[idx])
    shift = _max_shift(pg.optimized_poses(), correct_only.optimized_poses())
    print(f"{order} {cfg}: ATE DR {ate_dr:.3f}, correct only {ate_ref:.3f}, with the wrong group {ate_pg:.3f} m "
          f"(max pose difference {shift:.4f} m); wrong: {[status[w] for w in WRONG]}")
    assert all(status[w] == "pcm_inconsistent" for w in WRONG)
    correct = [(k, k - PER_LAP) for k in range(PER_LAP, len(idx))]
    assert all(status[c] == "kept" for c in correct) and len(status) == len(correct) + len(WRONG)
    assert correct_only.stats["closures_accepted"] == len(correct)
    stats = {k: v for k, v in pg.stats.items() if k not in ("dr_bias", "dr_scale")}  # their own tests
    assert stats == {"submaps": len(idx), "closures_accepted": len(correct),
                     "closures_rejected": {"pcm_inconsistent": len(WRONG)}, "update_failures": 0}
    assert ate_pg <= ate_dr
    assert abs(ate_pg - ate_ref) < 0.01 and shift < 0.05
    # the graph's factors are the ones in force: batch LM on them agrees with iSAM2
    assert _max_shift(pg.optimized_poses(), pg.batch_optimize()) < 0.05


def test_wrong_group_without_selection_ruins_the_map(scaled_sim, correct_only):
    """The failure this guards against: robust kernel only, the wrong group first → several times DR's ATE (with
    the DR factors' whole random walk; with a tenth of it, the default's dr_residual_fraction, the Cauchy kernel
    alone keeps the map near the correct closures' one: 5.48 vs 5.44 m, DR 8.36 m)."""
    _, T_true, T_dr, idx = scaled_sim
    pg = run_wrong_group(scaled_sim, BackendConfig(pcm=False, gate=False, dr_residual_fraction=1.0), "wrong_first")
    ate_dr, ate_pg = ate(T_dr[idx], T_true[idx]), ate(as_array(pg.optimized_poses()), T_true[idx])
    print(f"no selection, wrong group first: ATE {ate_pg:.2f} m vs DR {ate_dr:.2f} m")
    assert all(pg.closure_status()[w] == "kept" for w in WRONG)
    assert ate_pg > 3 * ate_dr
    stiff = run_wrong_group(scaled_sim, BackendConfig(pcm=False, gate=False), "wrong_first")
    ate_ok = ate(as_array(correct_only.optimized_poses()), T_true[idx])
    assert ate(as_array(stiff.optimized_poses()), T_true[idx]) < min(1.1 * ate_ok, ate_dr)


def test_clique_switch_removes_the_wrong_factors_and_reports_it(scaled_sim):
    """PCM alone, wrong group first: it is in the graph until the area's correct closures outnumber it; then its
    factors leave iSAM2 (last_changes says so) and the correct ones come in."""
    s, _, T_dr, idx = scaled_sim
    pg = PoseGraph(BackendConfig(gate=False), DRIFT)
    for k in range(REGION_END + 1):
        pg.add_submap(k, int(idx[k]) * NS, T_dr[idx[k]], travelled_m=float(s[idx[k]]))
    for w in WRONG:
        assert pg.add_loop_closure(_lc(scaled_sim, *w, shift=45.0))
    assert pg.stats["closures_accepted"] == 4 and pg.last_changes.added == (WRONG[-1],)
    n_base = pg._graph.size() - 4
    switched = None
    for k in range(PER_LAP, REGION_END + 1):
        ok = pg.add_loop_closure(_lc(scaled_sim, k, k - PER_LAP))
        if pg.last_changes.removed:
            switched = k
            assert ok and set(pg.last_changes.removed) == set(WRONG)
            assert set(pg.last_changes.added) == {(j, j - PER_LAP) for j in range(PER_LAP, k + 1)}
        else:
            assert ok == (switched is not None) and (not ok or pg.last_changes.added == ((k, k - PER_LAP),))
    assert switched is not None and switched - PER_LAP + 1 == len(WRONG) + 1  # the 5th correct one tips it
    assert pg._graph.size() == n_base + (REGION_END - PER_LAP + 1)
    assert all(pg.closure_status()[w] == "pcm_inconsistent" for w in WRONG)


# ------------------------------------------------------------------ max clique
def _brute_force(adj: list[int], weights: list[int], n: int) -> int:
    best = 0
    for mask in range(1, 1 << n):
        if all(mask & ~adj[v] & ~(1 << v) == 0 for v in members(mask)):
            best = max(best, sum(weights[v] for v in members(mask)))
    return best


def _random_graph(rng, n, p):
    A = np.triu(rng.random((n, n)) < p, 1)
    A = A | A.T
    return [bits(np.flatnonzero(A[i])) for i in range(n)]


def test_max_weight_clique_matches_brute_force():
    rng = np.random.default_rng(0)
    for trial in range(60):
        n = int(rng.integers(1, 13))
        adj = _random_graph(rng, n, float(rng.choice([0.2, 0.5, 0.8, 0.95])))
        weights = [int(w) for w in rng.integers(1, 4, n)] if trial % 2 else [1] * n
        clique, w, exact = max_weight_clique(adj, weights, (1 << n) - 1)
        assert exact and w == _brute_force(adj, weights, n) == sum(weights[v] for v in members(clique))
        assert all(clique & ~adj[v] & ~(1 << v) == 0 for v in members(clique))  # a clique
        none, w2, _ = max_weight_clique(adj, weights, (1 << n) - 1, lower=w)  # nothing beats the maximum
        assert none == 0 and w2 == w


def test_pool_keeps_a_maximum_clique_incrementally(monkeypatch):
    """Closures added and removed one at a time (consistency from a random graph): the pool's clique is always a
    clique of maximum size, and a tie never displaces the incumbent."""
    rng = np.random.default_rng(1)
    for trial in range(25):
        n = int(rng.integers(3, 11))
        A = np.triu(rng.random((n, n)) < float(rng.choice([0.4, 0.7, 0.9])), 1)
        A = A | A.T
        keys = [(100 + i, i) for i in range(n)]
        monkeypatch.setattr(ConsistencyPool, "test", lambda self, e, others, T, S: np.array(
            [0.0 if A[e.key[1], o.key[1]] else 1e9 for o in others]))
        pool, present = ConsistencyPool(CHI2), []
        for i in rng.permutation(n):
            before = set(pool.clique)
            pool.add(PoolEntry(keys[i], 0, 0, np.eye(4), np.eye(6)), None, None, set(pool.clique))
            present.append(int(i))
            ids = [k[1] for k in pool.clique]
            assert all(A[a, b] for a, b in itertools.combinations(ids, 2))
            sub = [bits(present.index(j) for j in present if A[v, j]) for v in present]
            omega = _brute_force(sub, [1] * len(present), len(present))
            assert len(pool.clique) == omega
            if len(pool.clique) == len(before):
                assert pool.clique == before  # the incumbent wins ties
        for i in rng.permutation(present)[: n // 2]:
            pool.remove(keys[i], set(pool.clique))
            present.remove(int(i))
            sub = [bits(present.index(j) for j in present if A[v, j]) for v in present]
            assert len(pool.clique) == (_brute_force(sub, [1] * len(present), len(present)) if present else 0)


def test_max_clique_fast_on_a_200_closure_pool():
    """~200 closures: 180 correct (a few spurious inconsistencies) and 5 wrong groups of 4 that agree within the
    group; exact, well under a second."""
    import time

    rng = np.random.default_rng(2)
    n = 200
    A = ~np.eye(n, dtype=bool)
    for g in range(5):
        grp = range(180 + 4 * g, 184 + 4 * g)
        for w in grp:
            for o in range(n):
                if o not in grp and (o >= 180 or rng.random() < 0.3):
                    A[w, o] = A[o, w] = False
    for i, j in rng.integers(0, 180, (20, 2)):
        A[i, j] = A[j, i] = i == j
    A &= ~np.eye(n, dtype=bool)
    adj = [bits(np.flatnonzero(A[i])) for i in range(n)]
    t = time.perf_counter()
    clique, w, exact = max_weight_clique(adj, [1] * n, (1 << n) - 1)
    dt = time.perf_counter() - t
    print(f"200-closure pool: clique of {w} in {dt * 1e3:.1f} ms")
    assert exact and dt < 1.0 and all(v < 180 for v in members(clique)) and w >= 160


# ------------------------------------------------------------------ pairwise consistency
def _straight(n=21, d=50.0, drift=None):
    model = DriftModel(drift)
    track, T = DriftTrack(model), np.array([geo.make_T(t=[k * d, 0.0, 0.0]) for k in range(n)])
    S = np.zeros((n, 6, 6))
    for k in range(n):
        track.add(k, T[k], k * d)
        A = geo.adjoint(T[k])
        S[k] = A @ track.relative_covariance(0, k) @ A.T
    return model, T, S


def _m2(T, S, a, b):
    """a, b: (source, target, T_target_source, cov)."""
    (sa, ta, Za, Ca), (sb, tb, Zb, Cb) = a, b
    m2, _ = cycle_mahalanobis2(Za[None], Ca[None], [sa], [ta], Zb[None], Cb[None], [sb], [tb], T, S)
    return float(m2[0])


@pytest.mark.parametrize("pair,segments", [(((10, 0), (11, 1)), 2), (((5, 0), (20, 10)), 15)],
                         ids=["disjoint", "overlapping"])
def test_pairwise_consistency_hand_made(pair, segments):
    """Straight track along x, DR = truth: the cycle's along-track variance is the two closures' plus the DR
    segments the cycle runs once (an overlap run forth and back cancels): 2 vs 15 segments of 50 m here."""
    model, T, S = _straight()
    (sa, ta), (sb, tb) = pair
    var_x = 2 * CLOSURE_COV[0, 0] + segments * model.segment_covariance(50.0)[0, 0]
    Z = lambda s, t, dx=0.0: geo.inv(T[t]) @ T[s] @ geo.make_T(t=[dx, 0.0, 0.0])  # noqa: E731
    a = (sa, ta, Z(sa, ta), CLOSURE_COV)
    for k_sigma, consistent in ((0.0, True), (2.0, True), (10.0, False)):
        b = (sb, tb, Z(sb, tb, k_sigma * np.sqrt(var_x)), CLOSURE_COV)
        m2 = _m2(T, S, a, b)
        assert m2 == pytest.approx(k_sigma ** 2, rel=1e-3, abs=1e-9)
        assert (m2 <= CHI2) == consistent
        assert _m2(T, S, b, a) == pytest.approx(m2, rel=1e-2, abs=1e-9)  # either direction


def test_cycle_covariance_matches_monte_carlo():
    """Curvy track, DR noise from the drift model, closure noise from the closures' covariances: the cycle's
    Mahalanobis² is chi-square(6) (mean 6, 0.1 % above the 0.999 quantile), for disjoint and overlapping cycles."""
    rng = np.random.default_rng(3)
    model, d, n, M = DriftModel(DriftConfig(yaw_deg=2.0)), 50.0, 26, 4000
    X = [np.eye(4)]
    for k in range(1, n):
        X.append(X[-1] @ geo.make_T(geo.rpy_to_R(0.0, 0.01 * np.sin(k), 0.3 if k % 5 == 0 else 0.0), [d, 0, 1.0]))
    X = np.array(X)
    track, S = DriftTrack(model), np.zeros((n, 6, 6))
    for k in range(n):
        track.add(k, X[k], k * d)
        A = geo.adjoint(X[k])
        S[k] = A @ track.relative_covariance(0, k) @ A.T

    def exp(xi):  # (M, 6) → (M, 4, 4), the tests' first-order exponential
        th = np.linalg.norm(xi[:, 3:], axis=1)[:, None, None]
        K = np.zeros((len(xi), 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -xi[:, 5], xi[:, 4], -xi[:, 3]
        K -= np.swapaxes(K, 1, 2)
        Kn = K / np.maximum(th, 1e-15)
        T = np.tile(np.eye(4), (len(xi), 1, 1))
        T[:, :3, :3] += np.sin(th) * Kn + (1 - np.cos(th)) * Kn @ Kn
        T[:, :3, 3] = xi[:, :3]
        return T

    L = np.linalg.cholesky(model.segment_covariance(d))
    T_dr = np.empty((M, n, 4, 4))
    T_dr[:, 0] = X[0]
    for k in range(1, n):  # T_k = T_{k-1} dT exp(xi), right perturbation in frame k
        T_dr[:, k] = T_dr[:, k - 1] @ (geo.inv(X[k - 1]) @ X[k]) @ exp(rng.standard_normal((M, 6)) @ L.T)
    C = np.diag([0.3, 0.2, 0.05, 0.002, 0.002, 0.004]) ** 2
    Lc = np.linalg.cholesky(C)
    for (sa, ta), (sb, tb) in (((12, 2), (20, 4)), ((8, 0), (24, 14))):
        Za = (geo.inv(X[ta]) @ X[sa]) @ exp(rng.standard_normal((M, 6)) @ Lc.T)
        Zb = (geo.inv(X[tb]) @ X[sb]) @ exp(rng.standard_normal((M, 6)) @ Lc.T)
        off = np.arange(M) * n
        m2, _ = cycle_mahalanobis2(Za, np.tile(C, (M, 1, 1)), off + sa, off + ta, Zb, np.tile(C, (M, 1, 1)),
                                   off + sb, off + tb, T_dr.reshape(-1, 4, 4), np.tile(S, (M, 1, 1)))
        print(f"cycle {(sa, ta)} / {(sb, tb)}: mean Mahalanobis² {m2.mean():.3f}, above chi2(0.999) "
              f"{np.mean(m2 > CHI2) * 100:.2f} %")
        assert 5.7 < m2.mean() < 6.3 and np.mean(m2 > CHI2) < 0.004


# ------------------------------------------------------------------ the gate
TIGHT = DriftConfig(horizontal_fraction=0.001, yaw_deg=0.05)  # 0.22 m per axis over 50 m


def _out_and_back(cfg, n_closures=6):
    """0..9 out along x every 50 m, 10..19 back on the same line: submap 19 - k above k. Closures 19-k -> k for
    k < n_closures pin the two legs together (relative poses known to a few cm)."""
    rng = np.random.default_rng(4)
    X = [geo.make_T(t=[50.0 * k, 0, 0]) for k in range(10)]
    X += [geo.make_T(geo.rot_z(np.pi), [50.0 * (19 - k), 0, 0]) for k in range(10, 20)]
    pg, model = PoseGraph(cfg, TIGHT), DriftModel(TIGHT)
    T = X[0]
    for k in range(20):
        if k:
            xi = np.linalg.cholesky(model.segment_covariance(50.0)) @ rng.standard_normal(6)
            T = T @ geo.inv(X[k - 1]) @ X[k] @ geo.make_T(geo.so3_exp(xi[3:]), xi[:3])
        pg.add_submap(k, (k + 1) * NS, T, travelled_m=50.0 * k)
    Z = lambda s, t, dx=0.0: closure(s, t, geo.inv(X[t]) @ X[s] @ geo.make_T(t=[dx, 0, 0]),  # noqa: E731
                                     stamps=((s + 1) * NS, (t + 1) * NS))
    for k in range(n_closures):
        assert pg.add_loop_closure(Z(19 - k, k))
    return pg, Z


@pytest.mark.parametrize("pcm", [False, True])
def test_gate_rejects_a_contradiction_and_accepts_within_uncertainty(pcm):
    """With the DR factors' whole random walk (the closures then inform the relative pose far beyond DR; with a
    tenth of it the bias prior's share is as large after the closures as before, and PCM is the check)."""
    pg, Z = _out_and_back(BackendConfig(pcm=pcm, dr_residual_fraction=1.0))
    assert not pg.add_loop_closure(Z(17, 3, dx=3.0))  # 3 m along-track where the estimate knows it to cm
    assert pg.closure_status()[(17, 3)] == ("pcm_inconsistent" if pcm else "inconsistent_with_graph")
    assert pg.last_changes == ((), ())
    assert pg.add_loop_closure(Z(16, 2, dx=0.05))  # 5 cm: within the closure's 10 cm
    assert pg.stats["closures_accepted"] == 7
    assert pg.stats["closures_rejected"] == {"pcm_inconsistent" if pcm else "inconsistent_with_graph": 1}


def test_gate_leaves_dr_only_relative_poses_to_pcm_and_the_detector():
    """No closure yet: the estimate of a relative pose is DR alone, the gate does not apply (gate_informed_ratio);
    set to 1 it gates against DR too."""
    pg, Z = _out_and_back(BackendConfig(pcm=False), n_closures=0)
    assert pg.add_loop_closure(Z(17, 3, dx=3.0))  # 3 m off, ~2 DR sigmas: within DR anyway
    pg, Z = _out_and_back(BackendConfig(pcm=False), n_closures=0)
    assert pg.add_loop_closure(Z(17, 3, dx=8.0))  # ~5 DR sigmas: not the gate's call here
    pg, Z = _out_and_back(BackendConfig(pcm=False, gate_informed_ratio=1.0), n_closures=0)
    assert not pg.add_loop_closure(Z(17, 3, dx=8.0))
    assert pg.closure_status()[(17, 3)] == "inconsistent_with_graph"


def test_held_closure_reconsidered_when_the_graph_changes_and_removal():
    """Gate only: a wrong closure gets in first (DR-only), a correct one next to it is held out by the gate; a map
    self-check removes the wrong one: the held one is gated again and comes in (last_changes reports both). No
    kernel, so that the wrong closure does pull the estimate (Cauchy would all but ignore an 8 m residual)."""
    pg, Z = _out_and_back(BackendConfig(pcm=False, robust_kernel="none"), n_closures=0)
    assert pg.add_loop_closure(Z(19, 0, dx=8.0))  # wrong, DR-only: not gated
    assert not pg.add_loop_closure(Z(18, 1))  # correct, contradicts the estimate the wrong one made
    assert pg.closure_status() == {(19, 0): "kept", (18, 1): "inconsistent_with_graph"}
    size = pg._graph.size()
    assert pg.remove_loop_closure(19, 0, "self_check")
    assert pg.last_changes.removed == ((19, 0),) and pg.last_changes.added == ((18, 1),)
    assert pg.closure_status() == {(19, 0): "removed:self_check", (18, 1): "kept"}
    assert pg._graph.size() == size and pg.stats["closures_accepted"] == 1
    assert pg.stats["closures_rejected"] == {"removed:self_check": 1}
    assert _max_shift(pg.optimized_poses(), pg.batch_optimize()) < 0.01
    assert not pg.remove_loop_closure(19, 0, "self_check")  # gone already
    assert not pg.remove_loop_closure(5, 4, "self_check")  # never there
    with pytest.raises(ValueError, match="reason"):
        pg.remove_loop_closure(18, 1, "")
    assert pg.add_loop_closure(Z(19, 0))  # the pair may come back (a correct one this time)


def test_remove_lets_the_competing_clique_in():
    """PCM, two contradicting closures: the first stays (incumbent wins the tie); removing it lets the other in."""
    pg, Z = _out_and_back(BackendConfig(gate=False), n_closures=0)
    assert pg.add_loop_closure(Z(19, 0, dx=30.0))
    assert not pg.add_loop_closure(Z(18, 1))
    assert pg.closure_status() == {(19, 0): "kept", (18, 1): "pcm_inconsistent"}
    assert pg.remove_loop_closure(0, 19, "self_check")  # either order of the ids
    assert pg.last_changes == (((18, 1),), ((19, 0),)) and pg.stats["closures_accepted"] == 1


def test_config_switches_and_ranges():
    cfg = from_dict(BackendConfig, {})
    assert cfg.pcm and cfg.gate and cfg.pcm_level == cfg.gate_level == 0.999
    for key, bad in (("pcm_level", 1.0), ("gate_level", 0.1), ("pcm", "yes"), ("gate_informed_ratio", 2.0)):
        with pytest.raises(ConfigError, match=key):
            from_dict(BackendConfig, {key: bad})
