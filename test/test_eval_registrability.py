"""The recall ceiling (evaluation/registrability.py) on synthetic seabeds with known truth: a rough seabed's
overlap is registrable, a flat one's and a straight trench's are not (the verifier's degeneracy test at the true
pose), and a source counts when any one of its overlapping targets is registrable."""
from __future__ import annotations

import numpy as np

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.config.detection import DetectionConfig
from bathy_lc_ros.evaluation.ground_truth import GroundTruth
from bathy_lc_ros.evaluation.registrability import registrable_sources
from bathy_lc_ros.types import Submap, Trajectory
from test_verification_registration import FLAT, ROUGH, TRENCH, cloud

T_T = geo.make_T(geo.rot_z(0.2), [0.0, 0.0, -30.0])  # target, at the origin
T_S = geo.make_T(geo.rot_z(1.1), [40.0, 15.0, -30.0])  # source, 40 m away


def mission(seabeds):
    """Submaps 0..k-1: targets at T_T, each over its own seabed; submap k: the source at T_S over the first one.
    DR = GT offset by 5 m (the ceiling ignores DR); GT at the submap stamps."""
    rng = np.random.default_rng(0)
    subs = [Submap(i, (i + 1) * 10**9, T_T, 0, 0, cloud(f, rng, T_T).astype(np.float32), 0.0)
            for i, f in enumerate(seabeds)]
    k = len(seabeds)
    E = geo.make_T(t=[5.0, -3.0, 0.0])
    subs.append(Submap(k, (k + 1) * 10**9, E @ T_S, 0, 0, cloud(seabeds[0], rng, T_S).astype(np.float32), 3000.0))
    poses = np.stack([T_T] * k + [T_S])
    gt = GroundTruth(Trajectory(np.array([s.stamp_ns for s in subs], dtype=np.int64), poses))
    return subs, gt


def ceiling(seabed, overlap=0.5, **kw):
    subs, gt = mission([seabed])
    return registrable_sources(subs, gt, {(1, 0): overlap}, [1], 0.2, DetectionConfig(), **kw)


def test_rough_seabed_is_registrable_flat_and_trench_are_not():
    rough, flat, trench = ceiling(ROUGH), ceiling(FLAT), ceiling(TRENCH)
    assert rough.sources == [1] and rough.sigmas_m[1] < 1.5
    assert flat.sources == [] and flat.sigmas_m[1] > 10.0  # x, y and yaw unconstrained: inflated
    assert trench.sources == [] and trench.sigmas_m[1] > 10.0  # along the axis
    assert rough.tested == flat.tested == 1


def test_a_source_counts_when_one_overlapping_target_is_registrable():
    # the source lies over the first target's seabed; the flat target truly overlaps more but constrains nothing
    subs, gt = mission([ROUGH, FLAT])
    src = subs[-1].id
    both = registrable_sources(subs, gt, {(src, 0): 0.4, (src, 1): 0.6}, [src], 0.2, DetectionConfig())
    assert both.sources == [src]
    below = registrable_sources(subs, gt, {(src, 0): 0.1, (src, 1): 0.6}, [src], 0.2, DetectionConfig())
    assert below.sources == []  # the rough target's overlap is below the positive threshold: not tested
    first = registrable_sources(subs, gt, {(src, 0): 0.4, (src, 1): 0.6}, [src], 0.2, DetectionConfig(),
                                max_targets=1)
    assert first.sources == []  # only the most-overlapping (flat) target tested


def test_periodic_seabed_is_not_registrable_when_dr_cannot_pin_the_wavelength():
    from test_detection_verify import EGG
    from bathy_lc_ros.config.drift import DriftConfig
    r = ceiling(EGG)  # the source travelled 3 km since the target: DR sigma > the 25 m wavelength
    assert r.sources == [] and r.sigmas_m[1] < 1.5  # well constrained locally, but ambiguous
    tight = DriftConfig(horizontal_fraction=0.001)  # 3 m: the neighbouring wavelengths are ruled out
    subs, gt = mission([EGG])
    assert registrable_sources(subs, gt, {(1, 0): 0.5}, [1], 0.2, DetectionConfig(), tight).sources == [1]
