"""DR's real quality, learned by the back-end (``backend.dr_scale_learning``), a mixin on PoseGraph's state.

The drift model is a guess about the vehicle. Set for a worse navigation suite than the one on board, it makes the
DR factors loose: closures a metre off (sand waves, low relief) then bend a DR that was better than they are, and
the DR bias (dr_bias.py), free under priors as loose as the model, turns those metres into a scale and course error
that it extrapolates over the whole mission (measured, SIMULATION, sand waves under a DR 5x better than the
demo's: ATE 1.6-1.9 m -> 4.7-7.0 m). The closures say how far DR really was off: each one's residual from the DR
relative pose has covariance k_walk^2 C_walk + k_bias^2 C_bias + C_closure if DR's random walk and bias are k_walk
and k_bias times the model's.

1. **Evidence** (:func:`~bathy_lc_ros.verification.drift.dr_evidence`): do the residuals exceed what the closures'
   own covariances explain? Where they clearly do (above ``dr_scale_max_evidence``), the closures have DR errors to
   correct and the model stays as configured: a random walk plus a constant bias does not describe every DR error
   (a heading random walk grows faster than either), and a model tightened on the many short pairs under-corrects
   the long ones (measured, SIMULATION, the demo's DR on low relief: ATE 2.0 -> 12.7 m with the fit applied).
2. **Fit** (:func:`~bathy_lc_ros.verification.drift.fit_dr_scales`): otherwise DR is as good as the closures can
   tell, and the maximum-likelihood (k_walk, k_bias) within [``dr_scale_min_sigma``, ``dr_scale_max_sigma``] go
   in: this mission's DR factors (x, y, yaw sigmas) times k_walk, its DR bias prior times k_bias. The graph is
   rebuilt from its factors (iSAM2 cannot change a factor's noise in place) and the gate's "informed" reference
   follows; PCM's cycle tests keep the model (their thresholds are calibrated on it), as the detector does.

The closures used are the PCM set's (in the graph or held out by the gate), so a DR tightened on the first few
cannot gate out the later ones that would show it too tight.
"""
from __future__ import annotations

import logging
import math

import gtsam
import numpy as np

from .. import geometry as geo
from ..verification.drift import HORIZONTAL, dr_evidence, fit_dr_scales
from .dr_bias import bias_key, bias_prior, bias_relative_covariance, distortion_error_key, distortion_error_prior

log = logging.getLogger("bathy_lc_ros.backend")

#: the scales are learned again only once the closures are this many times those of the last rebuild: a fit to a
#: few closures jumps, and each rebuild re-linearises the whole graph (paper mission, 914 submaps: ~5 s)
RELEARN_GROWTH = 1.5


class DrScaleLearning:
    """``_relearn_dr_scale()`` after the graph's closures change; state set up in PoseGraph.__init__ (_dr_k,
    _dr_k_closures, _dr_k_learned, _dr_rescales, _mission_base_start)."""

    def _own_closures(self) -> list:
        """The PCM set's closures within this mission (not onto a prior map), in the graph or held out by the gate:
        not only those in the graph, or a DR tightened by the first few closures could gate out the later ones that
        would show it too tight."""
        return sorted(k for k in self._pool.clique
                      if self._index[k[0]] >= self._first and self._index[k[1]] >= self._first)

    def learned_dr_scale(self, pairs: list | None = None) -> tuple[float, float]:
        """(k_walk, k_bias) learned from the PCM set's closures within this mission (``pairs``, by default
        :meth:`_own_closures`): (1, 1) below ``dr_scale_min_closures`` closures or above ``dr_scale_max_evidence``."""
        c = self.config
        pairs = self._own_closures() if pairs is None else pairs
        if len(pairs) < c.dr_scale_min_closures:
            return 1.0, 1.0
        h = list(HORIZONTAL)
        D, A, Ab, B = [], [], [], []
        for src, tgt in pairs:
            rec = self._closures[(src, tgt)]
            ns, nt = self._nodes[self._index[src]], self._nodes[self._index[tgt]]
            D.append(geo.se3_delta(geo.inv(nt.T_odom_submap) @ ns.T_odom_submap, rec.T)[h])
            A.append(self._track.relative_covariance(tgt, src)[np.ix_(h, h)])
            Ab.append(bias_relative_covariance(nt.T_odom_submap, ns.T_odom_submap, (ns.stamp_ns - nt.stamp_ns) * 1e-9,
                                               self._bias_sigmas)[np.ix_(h, h)] if c.dr_bias else np.zeros((3, 3)))
            B.append(rec.cov[np.ix_(h, h)])
        D, B = np.array(D), np.array(B)
        self._dr_evidence = dr_evidence(D, B)
        if self._dr_evidence > c.dr_scale_max_evidence:  # the closures see DR errors: the model stays
            return 1.0, 1.0
        return fit_dr_scales(D, np.array(A), np.array(Ab), B, c.dr_scale_min_sigma, c.dr_scale_max_sigma)

    def _relearn_dr_scale(self) -> bool:
        """Learn the scales again; rebuild the graph if either moved by more than ``dr_scale_rebuild_ratio`` →
        rebuilt (the caller then reconciles the closures again)."""
        c = self.config
        if not c.dr_scale_learning or len(self._mission) < 2:
            return False
        pairs = self._own_closures()
        n = len(pairs)
        if n < max(c.dr_scale_min_closures, RELEARN_GROWTH * self._dr_k_closures):
            return False
        k = self._dr_k_learned = self.learned_dr_scale(pairs)
        if max(abs(math.log(a / b)) for a, b in zip(k, self._dr_k)) <= math.log(c.dr_scale_rebuild_ratio):
            return False
        log.info("DR scale: the closures in the graph say DR's random walk is %.2fx the drift model's sigma and its "
                 "bias %.2fx the prior's (was %.2fx, %.2fx); rebuilding the graph", *k, *self._dr_k)
        self._dr_k, self._dr_k_closures = k, n
        self._dr_rescales += 1
        self._regenerate_mission_factors()
        self._version += 1  # held-out closures are gated again
        self._rebuild()
        self.update(c.iterations_per_closure)
        return True

    def _regenerate_mission_factors(self) -> None:
        """This mission's prior, bias prior, bias transitions and DR factors again, with the DR scale in force (the
        prior maps' factors before them stay)."""
        nodes = self._mission
        g, scratch = gtsam.NonlinearFactorGraph(), gtsam.Values()  # the variables exist already: values unused
        g.add(self._first_prior(nodes[0]))
        if self.config.dr_bias:
            last = self._bias_blocks[0][1]
            self._bias_blocks[0] = [nodes[0].stamp_ns, 0]
            g.add(bias_prior(bias_key(0), self._bias_sigmas_of(0)))
        if self._distortion_error_sigmas() is not None:
            g.add(distortion_error_prior(distortion_error_key(0), self._distortion_error_sigmas()))
        for prev, node in zip(nodes, nodes[1:]):
            g.add(self._dr_factor(prev, node, 0, g, scratch))
        if self.config.dr_bias and self._bias_blocks[0][1] != last:
            raise RuntimeError(f"DR scale: regenerated {self._bias_blocks[0][1] + 1} bias blocks, the graph has "
                               f"{last + 1}")
        base = gtsam.NonlinearFactorGraph()
        for i in range(self._mission_base_start):
            base.add(self._base.at(i))
        base.push_back(g)
        self._base = base
        self._graph_cache = None
