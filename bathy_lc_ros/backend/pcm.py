"""Pairwise consistency maximisation (PCM; Mangelson, Dominic, Eustice & Vasudevan, "Pairwise Consistent
Measurement Set Maximization for Robust Multi-robot Map Merging", ICRA 2018), numpy only.

Two loop closures a, b (``T_target_source`` = Z, covariance as a right perturbation in the source frame) are
consistent when the cycle

    C = Z_a · DR(s_a → s_b) · Z_b^-1 · DR(t_b → t_a)          (DR(i → j) = T_odom_i^-1 T_odom_j)

is the identity within its first-order uncertainty: r = (t_C, log R_C) with r^T Σ_C^-1 r ≤ chi2(6, level).
Σ_C holds both closures' covariances and the DR random walk of the two chain segments, all moved to the cycle's
end frame (t_a) with adjoints. The DR errors are the drift model's (verification/drift.py): left perturbations
``exp(ε_k) T_odom_k`` whose odom-frame covariances S_k are prefix sums over the track, so the covariance of a
segment (i, j] is S_j - S_i; when the two segments overlap (a cycle that runs part of the track forth and back)
their common part enters with the cross-covariance, i.e. it cancels exactly as it does physically.

The accepted set is the maximum clique of the consistency graph (exact branch and bound with a greedy-colouring
bound on Python-int bitsets, Tomita & Seki style), weighted so that among maximum cliques the one keeping most
closures already in the pose graph wins; the current clique (the incumbent) is replaced only by a strictly better
one; remaining ties go to the first clique in a fixed vertex order (degree, then (source, target) ids), which does
not depend on arrival order. Incremental: a new closure costs one vectorised test against the pool; the clique is
searched again only inside the new closure's neighbourhood, and only when it is not consistent with every member
(a maximum clique of the old pool plus a closure consistent with all of it is a maximum clique of the new pool).
"""
from __future__ import annotations

import logging
import sys
from dataclasses import dataclass

import numpy as np

from ..geometry import skew

log = logging.getLogger("bathy_lc_ros.backend")

Key = tuple[int, int]  # (source_id, target_id)

#: branch-and-bound node budget per clique search; past it the best clique found so far is used (logged)
SEARCH_BUDGET = 50_000


# ---------------------------------------------------------------------------------------------- SE(3), batched
def _inv(T: np.ndarray) -> np.ndarray:
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def adjoint_batch(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) → (..., 6, 6) adjoints for tangent order x y z rx ry rz (as geometry.adjoint)."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    A = np.zeros(T.shape[:-2] + (6, 6))
    A[..., :3, :3] = A[..., 3:, 3:] = R
    A[..., :3, 3:] = skew(t) @ R
    return A


def so3_log_batch(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) → (..., 3) rotation vectors; atan2 form, exact near 0 (near pi the axis is unreliable, the
    angle is not: enough for a gate)."""
    w = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.linalg.norm(w, axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    th = np.arctan2(s, c)
    scale = np.where(s > 1e-12, th / np.where(s > 1e-12, s, 1.0), 1.0)
    return w * scale[..., None]


def _sandwich(A: np.ndarray, S: np.ndarray, B: np.ndarray | None = None) -> np.ndarray:
    """A S B^T (B = A by default), batched."""
    return A @ S @ np.swapaxes(A if B is None else B, -1, -2)


def cycle_mahalanobis2(Z_a, cov_a, sa, ta, Z_b, cov_b, sb, tb, T_odom, S) -> tuple[np.ndarray, np.ndarray]:
    """Mahalanobis² of the cycle Z_a · DR(s_a → s_b) · Z_b^-1 · DR(t_b → t_a) (module docstring), vectorised.

    Z_*: (M, 4, 4) closures T_target_source; cov_*: (M, 6, 6) (x y z rx ry rz, right perturbation in the
    source frame); sa, ta, sb, tb: (M,) positions of the submaps along the track; T_odom: (N, 4, 4) DR poses by
    position; S: (N, 6, 6) odom-frame prefix sums of the DR segment covariances (S[0] = 0).
    → (m2 (M,), residual (M, 6) in the t_a frame).
    """
    sa, ta, sb, tb = (np.asarray(x, dtype=np.int64) for x in (sa, ta, sb, tb))
    B = _inv(T_odom[sa]) @ T_odom[sb]  # DR(s_a -> s_b)
    E = _inv(T_odom[tb]) @ T_odom[ta]  # DR(t_b -> t_a)
    Zb_inv = _inv(Z_b)
    DE = Zb_inv @ E
    C = Z_a @ B @ DE
    r = np.concatenate([C[:, :3, 3], so3_log_batch(C[:, :3, :3])], axis=1)
    A1 = adjoint_batch(_inv(B @ DE))  # closure a's right perturbation → cycle end
    A2 = adjoint_batch(_inv(DE))  # closure b (inverted) and DR(s_a -> s_b)'s right perturbation → cycle end
    cov = _sandwich(A1, cov_a) + _sandwich(A2, cov_b)
    # DR: x = ε_{s_b} - ε_{s_a} (odom frame) enters through G1, y = ε_{t_a} - ε_{t_b} through G2
    G1 = A2 @ adjoint_batch(_inv(T_odom[sb]))
    G2 = adjoint_batch(_inv(T_odom[ta]))
    lo1, hi1 = np.minimum(sa, sb), np.maximum(sa, sb)
    lo2, hi2 = np.minimum(ta, tb), np.maximum(ta, tb)
    P1, P2 = S[hi1] - S[lo1], S[hi2] - S[lo2]
    lo, hi = np.maximum(lo1, lo2), np.minimum(hi1, hi2)
    ov = hi > lo
    O = np.where(ov[:, None, None], S[np.where(ov, hi, 0)] - S[np.where(ov, lo, 0)], 0.0)
    sgn = (np.sign(sb - sa) * np.sign(ta - tb)).astype(float)[:, None, None]
    cross = sgn * _sandwich(G1, O, G2)
    cov = cov + _sandwich(G1, P1) + _sandwich(G2, P2) + cross + np.swapaxes(cross, -1, -2)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    try:
        x = np.linalg.solve(cov, r[..., None])[..., 0]
    except np.linalg.LinAlgError:  # a singular one in the batch: pseudo-inverse for all (rare)
        x = np.einsum("mij,mj->mi", np.linalg.pinv(cov), r)
    return np.einsum("mi,mi->m", r, x), r


# ---------------------------------------------------------------------------------------------- max clique
class _Budget(Exception):
    pass


def max_weight_clique(adj: list[int], weights: list[int], cand: int, lower: int = 0,
                      budget: int = SEARCH_BUDGET) -> tuple[int, int, bool]:
    """Heaviest clique inside the vertex bitset ``cand`` whose weight exceeds ``lower``.

    adj[v]: neighbours of v as a bitset (no self loop); weights > 0. Branch and bound, greedy colouring bound
    (sum over colour classes of the heaviest member), vertices taken in bit order (the caller orders them).
    → (clique bitset, weight, exact); (0, lower, exact) when no clique beats ``lower``. exact is False when the
    node budget ran out (the result is then the best found).
    """
    best = [0, lower]
    steps = [0]

    def expand(R: int, wR: int, P: int) -> None:
        order, bounds, U, acc = [], [], P, 0
        while U:  # greedy colour classes in bit order
            Q, cmax, start = U, 0, len(order)
            while Q:
                low = Q & -Q
                v = low.bit_length() - 1
                Q &= ~adj[v] & ~low
                U &= ~low
                order.append(v)
                if weights[v] > cmax:
                    cmax = weights[v]
            acc += cmax
            bounds.extend([acc] * (len(order) - start))
        for i in range(len(order) - 1, -1, -1):
            if wR + bounds[i] <= best[1]:
                return
            steps[0] += 1
            if steps[0] > budget:
                raise _Budget
            v = order[i]
            bit = 1 << v
            Rn, wn, Pn = R | bit, wR + weights[v], P & adj[v]
            if Pn:
                expand(Rn, wn, Pn)
            elif wn > best[1]:
                best[0], best[1] = Rn, wn
            P &= ~bit

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, cand.bit_count() + 100))  # one level per clique member
    try:
        expand(0, 0, cand)
        exact = True
    except _Budget:
        exact = False
    finally:
        sys.setrecursionlimit(limit)
    return best[0], best[1], exact


def bits(members) -> int:
    out = 0
    for v in members:
        out |= 1 << int(v)
    return out


def members(b: int) -> list[int]:
    out = []
    while b:
        low = b & -b
        out.append(low.bit_length() - 1)
        b ^= low
    return out


# ---------------------------------------------------------------------------------------------- the pool
@dataclass
class PoolEntry:
    key: Key
    src: int  # position along the track
    tgt: int
    Z: np.ndarray  # (4, 4) T_target_source
    cov: np.ndarray  # (6, 6) floored closure covariance


class ConsistencyPool:
    """The closures that passed validation, their pairwise consistency and the current maximum clique.

    ``enabled=False``: every closure is consistent with every other (the clique is the whole pool).
    """

    def __init__(self, threshold: float, enabled: bool = True):
        self.threshold, self.enabled = float(threshold), bool(enabled)
        self._slot: dict[Key, int] = {}
        self._entries: list[PoolEntry | None] = []
        self._free: list[int] = []
        self._adj = np.zeros((0, 0), dtype=bool)
        self.clique: set[Key] = set()
        self.searches = 0  # clique searches run (diagnostics)
        self.inexact = 0  # searches that ran out of budget

    def __contains__(self, key: Key) -> bool:
        return key in self._slot

    def __len__(self) -> int:
        return len(self._slot)

    def keys(self) -> list[Key]:
        return list(self._slot)

    def consistent(self, a: Key, b: Key) -> bool:
        return bool(self._adj[self._slot[a], self._slot[b]])

    def _grow(self) -> int:
        if self._free:
            return self._free.pop()
        n = len(self._entries)
        if n == len(self._adj):
            cap = max(16, 2 * n)
            adj = np.zeros((cap, cap), dtype=bool)
            adj[:n, :n] = self._adj
            self._adj = adj
        self._entries.append(None)
        return n

    def test(self, e: PoolEntry, others: list[PoolEntry], T_odom: np.ndarray, S: np.ndarray) -> np.ndarray:
        """Mahalanobis² of e against each of ``others``; each pair evaluated in one canonical direction (the
        smaller (source, target) key is closure a), so a pair's verdict does not depend on which came first."""
        if not others:
            return np.zeros(0)
        first = np.array([e.key < o.key for o in others])
        a = [e if f else o for f, o in zip(first, others)]
        b = [o if f else e for f, o in zip(first, others)]
        m2, _ = cycle_mahalanobis2(np.array([x.Z for x in a]), np.array([x.cov for x in a]), [x.src for x in a],
                                   [x.tgt for x in a], np.array([x.Z for x in b]), np.array([x.cov for x in b]),
                                   [x.src for x in b], [x.tgt for x in b], T_odom, S)
        return m2

    def add(self, e: PoolEntry, T_odom: np.ndarray, S: np.ndarray, in_graph: set[Key]) -> None:
        """Pairwise tests against the pool, then the (incrementally) updated maximum clique."""
        if e.key in self._slot:
            raise ValueError(f"closure {e.key} is already in the pool")
        others = [x for x in self._entries if x is not None]
        slot = self._grow()
        self._entries[slot], self._slot[e.key] = e, slot
        self._adj[slot, :] = self._adj[:, slot] = False
        if not self.enabled:
            self.clique.add(e.key)
            return
        m2 = self.test(e, others, T_odom, S)
        for o, ok in zip(others, m2 <= self.threshold):
            self._adj[slot, self._slot[o.key]] = self._adj[self._slot[o.key], slot] = ok
        inconsistent = [k for k in self.clique if not self._adj[slot, self._slot[k]]]
        if not inconsistent:
            self.clique.add(e.key)
            return
        log.debug("closure %s inconsistent with %d of the %d clique members", e.key, len(inconsistent),
                  len(self.clique))
        nbrs = [self._slot[o.key] for o in others if self._adj[slot, self._slot[o.key]]]
        if len(nbrs) < len(self.clique):
            return  # a clique with it needs one member more than the incumbent: too few neighbours
        found = self._search(nbrs, in_graph, forced=slot)
        if found is not None:
            self.clique = found

    def remove(self, key: Key, in_graph: set[Key]) -> None:
        """Drop a closure (and its tests); if it was in the clique, look again for a better one."""
        slot = self._slot.pop(key)
        self._entries[slot] = None
        self._adj[slot, :] = self._adj[:, slot] = False
        self._free.append(slot)
        if key in self.clique:
            self.clique.discard(key)
            if self.enabled:
                found = self._search(list(self._slot.values()), in_graph)
                if found is not None:
                    self.clique = found
            else:
                self.clique = set(self._slot)

    def _weight(self, key: Key, in_graph: set[Key], n: int) -> int:
        return (n + 1) + (1 if key in in_graph else 0)  # size first, then closures kept in the graph

    def _search(self, slots: list[int], in_graph: set[Key], forced: int | None = None) -> set[Key] | None:
        """Best clique within ``slots`` (plus ``forced``, which must be adjacent to all of them) that beats the
        incumbent clique, or None."""
        n = len(self._slot)
        keys = [self._entries[s].key for s in slots]
        w_inc = sum(self._weight(k, in_graph, n) for k in self.clique)
        w_forced = 0 if forced is None else self._weight(self._entries[forced].key, in_graph, n)
        if not slots:
            return {self._entries[forced].key} if forced is not None and w_forced > w_inc else None
        sub = self._adj[np.ix_(slots, slots)]
        deg = sub.sum(axis=1)
        order = sorted(range(len(slots)), key=lambda i: (-int(deg[i]), keys[i]))
        sub = sub[np.ix_(order, order)]
        rows = [int.from_bytes(np.packbits(row, bitorder="little").tobytes(), "little") for row in sub]
        wts = [self._weight(keys[i], in_graph, n) for i in order]
        self.searches += 1
        clique, w, exact = max_weight_clique(rows, wts, (1 << len(order)) - 1, lower=w_inc - w_forced)
        if not exact:
            self.inexact += 1
            log.warning("PCM: the maximum-clique search over %d closures ran out of its budget (%d nodes); using "
                        "the best clique found", len(slots), SEARCH_BUDGET)
        if not clique:
            return None
        out = {keys[order[i]] for i in members(clique)}
        if forced is not None:
            out.add(self._entries[forced].key)
        return out
