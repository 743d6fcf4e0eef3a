"""Point-cloud ops in pure PyTorch (no compiled extensions): FPS, ball query, gather, k-NN interpolation.

Each op has a loop twin in :mod:`ops_naive` (the specification); tests check fast == naive.
FPS uses exact squared distances; ball query / k-NN use the BLAS form |a|² + |b|² − 2a·b (see :func:`sq_dist`),
so on float64 test inputs they match the loop twins except on ties within ~1e-12 of a boundary.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor


WINDOWED_CPU = True  # CPU fast paths: x-sorted windows, k-d tree k-NN (False: the GPU's brute force; tests flip it)


class BallQuery(NamedTuple):
    idx: Tensor  # (B, S, K) int64 neighbour indices into the N points
    count: Tensor  # (B, S) int64 points found in the ball (capped at K); 0 = empty ball


def _check_xyz(name: str, x: Tensor) -> None:
    if not isinstance(x, Tensor) or x.dim() != 3 or x.shape[-1] != 3:
        raise ValueError(f"{name}: expected a (B, N, 3) tensor, got {getattr(x, 'shape', type(x))}")


def sq_dist(a: Tensor, b: Tensor) -> Tensor:
    """Squared distances (B, S, N) between a (B, S, 3) and b (B, N, 3): |a|² + |b|² − 2 a·b (BLAS), ≥ 0.

    Rounding error ~ eps · |x|² (float32, |x| ≤ 100 m: ~1e-3 m²); identical points give identical rows.
    """
    aa = (a * a).sum(-1, keepdim=True)
    bb = (b * b).sum(-1)[:, None, :]
    return torch.baddbmm(bb, a, b.transpose(1, 2), alpha=-2.0).add_(aa).clamp_(min=0.0)


def _fps_np(x: np.ndarray, S: int, far: int) -> np.ndarray:
    """FPS of one cloud x (N, 3); same arithmetic and tie rule (first max) as the torch loop."""
    X, Y, Z = (np.ascontiguousarray(x[:, i]) for i in range(3))
    dist = np.full(len(x), np.inf, dtype=x.dtype)
    t, u = np.empty_like(X), np.empty_like(X)
    out = np.empty(S, dtype=np.int64)
    for i in range(S):
        out[i] = far
        np.subtract(X, X[far], out=t)
        np.multiply(t, t, out=t)
        np.subtract(Y, Y[far], out=u)
        np.multiply(u, u, out=u)
        np.add(t, u, out=t)
        np.subtract(Z, Z[far], out=u)
        np.multiply(u, u, out=u)
        np.add(t, u, out=t)
        np.minimum(dist, t, out=dist)
        far = int(dist.argmax())
    return out


@torch.no_grad()
def farthest_point_sample(xyz: Tensor, n_samples: int, start_idx: int | Tensor | None = 0,
                          generator: torch.Generator | None = None, backend: str = "auto") -> Tensor:
    """Farthest point sampling. xyz (B, N, 3) → indices (B, S) int64, in selection order.

    ``start_idx``: an int (same first point for every cloud), a (B,) tensor, or None (random start from
    ``generator``). Ties in the running max distance pick the lowest index (``argmax`` semantics), so
    duplicates are only chosen after every distinct point has been taken. ``backend``: 'auto' (numpy loop on
    CPU, torch loop on GPU), 'numpy' or 'torch' — identical results.
    """
    _check_xyz("xyz", xyz)
    B, N, _ = xyz.shape
    if not 1 <= n_samples <= N:
        raise ValueError(f"n_samples must be in [1, {N}], got {n_samples}")
    if start_idx is None:
        far = torch.randint(0, N, (B,), generator=generator).to(xyz.device)
    elif isinstance(start_idx, Tensor):
        far = start_idx.to(device=xyz.device, dtype=torch.long).reshape(B)
    else:
        if not 0 <= start_idx < N:
            raise ValueError(f"start_idx must be in [0, {N}), got {start_idx}")
        far = torch.full((B,), int(start_idx), dtype=torch.long, device=xyz.device)
    if backend not in ("auto", "numpy", "torch"):
        raise ValueError(f"backend must be auto|numpy|torch, got {backend!r}")
    if backend == "numpy" or (backend == "auto" and xyz.device.type == "cpu"):  # numpy loop: ~4x less per-step overhead than torch ops on CPU
        x = xyz.detach().cpu().numpy()
        return torch.from_numpy(np.stack([_fps_np(x[b], n_samples, int(far[b])) for b in range(B)])).to(xyz.device)
    out = torch.empty(B, n_samples, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    xt = xyz.transpose(1, 2).contiguous()  # (B, 3, N)
    ar = torch.arange(B, device=xyz.device)
    for i in range(n_samples):
        out[:, i] = far
        d = (xt - xt[ar, :, far][:, :, None]).square_().sum(1)  # (dx² + dy²) + dz²
        torch.minimum(dist, d, out=dist)
        far = dist.argmax(dim=1)
    return out


@torch.no_grad()
def ball_query(xyz: Tensor, centers: Tensor, radius: float, k: int, chunk: int = 128) -> BallQuery:
    """PointNet++ ball query: for each centre, the first ``k`` points (lowest indices) with d² < r².

    xyz (B, N, 3), centers (B, S, 3) → idx (B, S, k). Rows with fewer than k points are padded with the
    first found index (as PointNet++); an empty ball (centre far from every point) gets its nearest point.
    Speed: points and centres are sorted by x; each chunk of centres only sees the points whose x lies within
    the chunk's x range ± r (exact: a point in the ball has |dx| < r).
    """
    _check_xyz("xyz", xyz)
    _check_xyz("centers", centers)
    if xyz.shape[0] != centers.shape[0]:
        raise ValueError(f"batch mismatch: xyz {tuple(xyz.shape)} vs centers {tuple(centers.shape)}")
    if radius <= 0 or k < 1:
        raise ValueError(f"radius must be > 0 and k >= 1, got radius={radius}, k={k}")
    B, N, _ = xyz.shape
    S = centers.shape[1]
    r2 = float(radius) ** 2
    margin = float(radius) * (1 + 1e-6) + 1e-6
    idx_out = torch.empty(B, S, k, dtype=torch.long, device=xyz.device)
    cnt_out = torch.empty(B, S, dtype=torch.long, device=xyz.device)
    windowed = xyz.device.type == "cpu" and WINDOWED_CPU  # on GPU brute force in big chunks (no host syncs per chunk)
    chunk = chunk if windowed else max(chunk, 1024)
    for b in range(B):
        xs, order = xyz[b, :, 0].sort(stable=True)
        pts = xyz[b, order]
        corder = centers[b, :, 0].argsort(stable=True)
        for s0 in range(0, S, chunk):
            ci = corder[s0:s0 + chunk]
            c = centers[b, ci]
            lo, hi = 0, N
            if windowed:
                lo = int(torch.searchsorted(xs, c[:, 0].min() - margin))
                hi = int(torch.searchsorted(xs, c[:, 0].max() + margin, right=True))
            if hi > lo:
                widx, o = order[lo:hi].sort()  # window columns in original index order
                inside = sq_dist(c[None], pts[lo:hi][o][None])[0] < r2  # (s, w)
                pos = inside.cumsum(1)  # rank of each inside point within its row
                row, col = (inside & (pos <= k)).nonzero(as_tuple=True)
                cnt = pos[:, -1].clamp(max=k)
                sel = torch.full((len(ci), min(k, hi - lo)), N, dtype=torch.long, device=xyz.device)
                sel[row, pos[row, col] - 1] = widx[col]
            else:
                sel = torch.full((len(ci), 1), N, dtype=torch.long, device=xyz.device)
                cnt = torch.zeros(len(ci), dtype=torch.long, device=xyz.device)
            first = sel[:, 0]
            empty = cnt == 0
            if bool(empty.any()):  # nearest point overall
                first = first.clone()
                first[empty] = sq_dist(c[None, empty], xyz[b:b + 1])[0].argmin(-1)
            if sel.shape[1] < k:
                sel = torch.cat([sel, sel.new_full((len(ci), k - sel.shape[1]), N)], dim=-1)
            idx_out[b, ci] = torch.where(sel >= N, first[:, None], sel)
            cnt_out[b, ci] = cnt
    return BallQuery(idx_out, cnt_out)


def gather_points(x: Tensor, idx: Tensor) -> Tensor:
    """x (B, N, C), idx (B, *I) int64 → (B, *I, C). Differentiable in x."""
    if x.dim() != 3:
        raise ValueError(f"x: expected (B, N, C), got {tuple(x.shape)}")
    if idx.shape[0] != x.shape[0]:
        raise ValueError(f"batch mismatch: x {tuple(x.shape)} vs idx {tuple(idx.shape)}")
    B, N, C = x.shape
    flat = (idx + torch.arange(B, device=idx.device).view(B, *([1] * (idx.dim() - 1))) * N).reshape(-1)
    return x.reshape(B * N, C).index_select(0, flat).reshape(*idx.shape, C)


def group_points(xyz: Tensor, feat: Tensor | None, centers: Tensor, idx: Tensor) -> Tensor:
    """Grouped [feature ⊕ (xyz − centre)] for idx (B, S, K) → (B, S, K, C + 3) (C = 0 when feat is None)."""
    rel = gather_points(xyz, idx) - centers[:, :, None, :]
    if feat is None:
        return rel
    return torch.cat([gather_points(feat, idx), rel], dim=-1)


class KNN(NamedTuple):
    idx: Tensor  # (B, N, k) int64, ascending distance
    dist2: Tensor  # (B, N, k) squared distances


def _knn_rows(q: Tensor, ref: Tensor, ref_idx: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """k nearest of ref (w, 3) for q (n, 3), ties → lower ref_idx → (original idx (n, k), d² (n, k))."""
    d2 = sq_dist(q[None], ref[None])[0]
    if k == 1:
        v, i = d2.min(dim=-1, keepdim=True)  # first minimum; ref_idx is ascending within a sorted window
        return ref_idx[i], v
    v, i = d2.topk(min(ref.shape[0], k + 4), dim=-1, largest=False, sorted=False)  # spare candidates for ties
    i = ref_idx[i]
    i, o = i.sort(dim=-1)
    v = v.gather(-1, o)
    v, o = v.sort(dim=-1, stable=True)
    return i.gather(-1, o)[:, :k], v[:, :k]


def _knn_kdtree(q: Tensor, ref: Tensor, k: int, all_idx: Tensor) -> tuple[Tensor, Tensor]:
    """CPU: scipy's k-d tree proposes k + 4 candidates per query; the exact d² (same arithmetic as the loop
    twin) and the index tie rule are then applied in torch. Rows whose candidates may hide a tie are redone."""
    from scipy.spatial import cKDTree

    S = ref.shape[0]
    kk = min(S, k + 4)
    d_kd, cand = cKDTree(ref.numpy().astype(np.float64)).query(q.numpy().astype(np.float64), k=kk)
    cand = torch.from_numpy(np.asarray(cand, dtype=np.int64).reshape(len(q), kk))
    diff = ref[cand] - q[:, None, :]
    v = (diff[..., 0] ** 2 + diff[..., 1] ** 2) + diff[..., 2] ** 2
    i, o = cand.sort(dim=-1)
    v, o = v.gather(-1, o).sort(dim=-1, stable=True)
    i, v = i.gather(-1, o)[:, :k], v[:, :k]
    if kk < S:  # the last candidate as close as the k-th (ties beyond the candidates): brute force
        d_kd = torch.from_numpy(np.asarray(d_kd, dtype=np.float64).reshape(len(q), kk))
        redo = d_kd[:, -1] <= d_kd[:, k - 1] * (1 + 1e-6) + 1e-9
        if bool(redo.any()):
            i[redo], v[redo] = _knn_rows(q[redo], ref, all_idx, k)
    return i, v


@torch.no_grad()
def knn(query: Tensor, ref: Tensor, k: int, chunk: int = 256) -> KNN:
    """k nearest ref points (B, S, 3) for each query point (B, N, 3); ties → lower index.

    Windowed like :func:`ball_query`: queries sorted by x, each chunk searches ref points within its x range
    ± w; rows whose k-th distance is not < the distance to the window's x edges are redone over all points.
    """
    _check_xyz("query", query)
    _check_xyz("ref", ref)
    B, N, _ = query.shape
    S = ref.shape[1]
    if not 1 <= k <= S:
        raise ValueError(f"k must be in [1, {S}], got {k}")
    idx = torch.empty(B, N, k, dtype=torch.long, device=query.device)
    dd = torch.empty(B, N, k, dtype=query.dtype, device=query.device)
    all_idx = torch.arange(S, device=ref.device)
    if query.device.type == "cpu" and WINDOWED_CPU:
        for b in range(B):
            idx[b], dd[b] = _knn_kdtree(query[b], ref[b], k, all_idx)
        return KNN(idx, dd)
    for b in range(B):
        rs, rorder = ref[b, :, 0].sort(stable=True)
        rp = ref[b, rorder]
        ext = (ref[b, :, :2].max(0).values - ref[b, :, :2].min(0).values).clamp(min=1e-6)
        w = 2.0 * float(torch.sqrt(ext[0] * ext[1] * max(k, 4) / S))  # ~ a few mean spacings
        qorder = query[b, :, 0].argsort(stable=True)
        if query.device.type != "cpu" or not WINDOWED_CPU:  # GPU: one window = everything
            w = float("inf")
        for n0 in range(0, N, chunk):
            qi = qorder[n0:n0 + chunk]
            q = query[b, qi]
            x0, x1 = float(q[:, 0].min()) - w, float(q[:, 0].max()) + w
            lo, hi = int(torch.searchsorted(rs, x0)), int(torch.searchsorted(rs, x1, right=True))
            redo = torch.ones(len(qi), dtype=torch.bool, device=q.device)
            if hi - lo >= k:
                # sort window by original index so 'first minimum' / index tie-break refer to original order
                widx, o = rorder[lo:hi].sort()
                i, v = _knn_rows(q, rp[lo:hi][o], widx, k)
                gap = torch.minimum(q[:, 0] - (rs[lo - 1] if lo > 0 else -float("inf")),
                                    (rs[hi] if hi < S else float("inf")) - q[:, 0])
                redo = ~(v[:, -1] < gap * gap)  # a point outside the window could be as close
                idx[b, qi], dd[b, qi] = i, v
            if bool(redo.any()):
                i, v = _knn_rows(q[redo], ref[b], all_idx, k)
                idx[b, qi[redo]], dd[b, qi[redo]] = i, v
    return KNN(idx, dd)


def interpolate_knn(xyz_dst: Tensor, xyz_src: Tensor, feat_src: Tensor, k: int = 3, eps: float = 1e-16) -> Tensor:
    """Inverse-squared-distance interpolation from k nearest src points (PyG ``knn_interpolate``).

    xyz_dst (B, N, 3), xyz_src (B, S, 3), feat_src (B, S, C) → (B, N, C); k is capped at S.
    """
    if feat_src.dim() != 3 or feat_src.shape[:2] != xyz_src.shape[:2]:
        raise ValueError(f"feat_src {tuple(feat_src.shape)} does not match xyz_src {tuple(xyz_src.shape)}")
    k = min(k, xyz_src.shape[1])
    if k == 1 and xyz_src.shape[1] == 1:
        return feat_src.expand(-1, xyz_dst.shape[1], -1)
    nn_ = knn(xyz_dst, xyz_src, k)
    w = 1.0 / nn_.dist2.clamp(min=eps)
    w = (w / w.sum(-1, keepdim=True)).to(feat_src.dtype)
    return (gather_points(feat_src, nn_.idx) * w[..., None]).sum(dim=2)
