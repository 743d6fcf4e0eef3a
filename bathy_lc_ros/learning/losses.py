"""Weighted triplet loss (paper Eq. 1 + Sec. IV-C): L = Σ_B w'_t · [‖ξa − ξp‖ − ‖ξa − ξn‖ + γ]+.

w' = anchor keypoint weights normalised over the minibatch (Σ w' = 1, as Yew & Lee 2018 / the authors' code).

Can ψ collapse? The normalisation makes L invariant to a common scale of w, so ψ cannot win by shrinking
all weights (softplus also keeps them > 0). ∂L/∂w_t = (h_t − L)/Σw: ψ is pushed to raise weights where the
hinge h_t is below the minibatch mean (distinctive, well-matched anchors) and lower them elsewhere — the
intended saliency. Two degenerate directions remain: (1) all w equal — a stationary point only if every h_t
is equal (e.g. all 0 once every triplet is satisfied, where nothing learns anyway); (2) weight concentrating
on a few easy anchors, which starves ξ of gradient on the rest. (2) is bounded here by a minimum weight
share: w' = (1 − λ)·w/Σw + λ/T (``uniform_mix`` λ, default 0.1) so every triplet keeps ≥ λ/T of the loss.
Training logs the coefficient of variation of w (``weight_cv``): ~0 means ψ has collapsed to uniform.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor


class TripletLoss(NamedTuple):
    loss: Tensor  # () scalar
    hinge: Tensor  # (T,) per-triplet hinge
    weights: Tensor  # (T,) normalised w'
    d_pos: Tensor  # (T,)
    d_neg: Tensor  # (T,)


def weighted_triplet_loss(xi_a: Tensor, xi_p: Tensor, xi_n: Tensor, w: Tensor, margin: float = 1.0,
                          uniform_mix: float = 0.1) -> TripletLoss:
    """xi_* (T, W), w (T,) ≥ 0 raw keypoint weights of the anchors."""
    if not (xi_a.shape == xi_p.shape == xi_n.shape) or xi_a.dim() != 2 or w.shape != xi_a.shape[:1]:
        raise ValueError(f"shapes: xi_a {tuple(xi_a.shape)}, xi_p {tuple(xi_p.shape)}, xi_n {tuple(xi_n.shape)}, "
                         f"w {tuple(w.shape)}; expected (T, W) x3 and (T,)")
    if not 0.0 <= uniform_mix <= 1.0:
        raise ValueError(f"uniform_mix must be in [0, 1], got {uniform_mix}")
    T = xi_a.shape[0]
    if T == 0:
        raise ValueError("no triplets")
    d_pos = (xi_a - xi_p).norm(dim=-1)
    d_neg = (xi_a - xi_n).norm(dim=-1)
    hinge = torch.relu(d_pos - d_neg + margin)
    wn = (1.0 - uniform_mix) * w / w.sum().clamp(min=1e-12) + uniform_mix / T
    return TripletLoss((wn * hinge).sum(), hinge, wn, d_pos, d_neg)
