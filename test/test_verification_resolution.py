"""The resolution test (verification/resolution.py) on synthetic seabeds with known truth: along lineations that do
not vary at all the local information claims decimetres where the fit cannot tell poses metres apart; the test
says unresolved there, resolved across them and on rough seabed, and the verifier rejects such a closure."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bathy_lc_ros import geometry as geo
from bathy_lc_ros.config.base import ConfigError, from_dict
from bathy_lc_ros.config.detection import DetectionConfig
from bathy_lc_ros.types import Submap
from bathy_lc_ros.verification.information import constraint_information
from bathy_lc_ros.verification.resolution import shift_resolution, weakest_horizontal_direction
from bathy_lc_ros.verification.surface import build_surface
from test_detection_verify import verify
from test_verification_registration import ROUGH, cloud

LINEATIONS = lambda x, y: 1.5 * np.sin(2 * np.pi * x / 60.0)  # noqa: E731  ridges along y, 60 m apart, 1.5 m


def two_submaps(f, seed, noise=0.2):
    """Target and source submaps 43 m apart (turned 0.2 / 1.1 rad) over ``f``, independent noise; their true
    relative pose."""
    rng = np.random.default_rng(seed)
    T_world_target = geo.make_T(geo.rot_z(0.2), [0.0, 0.0, -30.0])
    T_world_source = geo.make_T(geo.rot_z(1.1), [40.0, 15.0, -30.0])
    Pt, Ps = cloud(f, rng, T_world_target, noise=noise), cloud(f, rng, T_world_source, noise=noise)
    return Pt, Ps, T_world_target, T_world_source, geo.inv(T_world_target) @ T_world_source


def test_along_featureless_lineations_the_information_claims_decimetres_but_nothing_is_resolved():
    for seed in range(2):
        Pt, Ps, _Tt, T_world_source, T_true = two_submaps(LINEATIONS, seed)
        S, Pfit = build_surface(Pt), Ps[::2]
        info = constraint_information(S, Pfit, T_true)
        u = weakest_horizontal_direction(info.data_covariance)
        assert abs((T_world_source[:2, :2] @ u)[1]) > 0.99  # the weakest direction is the ridges' axis (world y)
        sigma_u = math.sqrt(u @ info.data_covariance[:2, :2] @ u)
        assert sigma_u < 0.2  # the noisy normals' tilt reads as relief along the axis: the local claim
        along = shift_resolution(S, Pfit, T_true, u)
        across = shift_resolution(S, Pfit, T_true, np.array([-u[1], u[0]]))
        assert math.isinf(along.resolved_m) and len(along.z) == 5 and np.all(along.z < 3.0), along
        assert across.resolved_m <= 2.0, across


def test_rough_seabed_is_resolved_within_a_metre_or_two():
    Pt, Ps, _Tt, _Ts, T_true = two_submaps(ROUGH, 3, noise=0.05)
    S, Pfit = build_surface(Pt), Ps[::2]
    info = constraint_information(S, Pfit, T_true)
    r = shift_resolution(S, Pfit, T_true, weakest_horizontal_direction(info.data_covariance))
    assert r.resolved_m <= 2.0 and r.z[-1] >= 3.0, r


def test_verifier_rejects_a_closure_metres_along_the_lineations_as_unresolved():
    """GICP from DR cannot move along ridges that do not vary: with the landscape ambiguity test off, the pair would
    be published metres off with a sub-metre sigma; the resolution test alone rejects it."""
    Pt, Ps, T_world_target, T_world_source, T_true = two_submaps(LINEATIONS, 1)
    T_dr_error = geo.make_T(geo.rot_z(math.radians(0.3)), [1.0, -8.0, 0.0])
    t = Submap(0, 10**9, T_world_target, 0, 0, Pt.astype(np.float32), 0.0)
    s = Submap(1, 2 * 10**9, T_dr_error @ T_world_source, 0, 0, Ps.astype(np.float32), 3000.0)
    off = verify(s, t, None, 10.0, ambiguity=False)  # the default: the test off
    assert off.status == "closure" and geo.pose_error(off.closure.T_target_source, T_true)[0] > 5.0
    assert np.sqrt(np.linalg.eigvalsh(off.closure.covariance[:2, :2]))[1] < 2.5
    on = verify(s, t, None, 10.0, ambiguity=False, resolution_min_z=3.0)
    assert on.status == "unresolved", on.status


def test_shifts_are_level_in_a_tilted_submap_frame():
    """Submap frames carry the vehicle's roll: a shift in the frame's own x-y plane also moves the source up or
    down, and the depth offset alone "resolves" it. Moved level (perpendicular to the world's up in the target
    frame), the lineations' axis stays unresolved."""
    rng = np.random.default_rng(5)
    T_world_target = geo.make_T(geo.rpy_to_R(np.radians(4.0), 0.0, 0.2), [0.0, 0.0, -30.0])
    T_world_source = geo.make_T(geo.rpy_to_R(np.radians(-3.0), 0.0, 1.1), [40.0, 15.0, -30.0])
    Pt, Ps = cloud(LINEATIONS, rng, T_world_target, noise=0.2), cloud(LINEATIONS, rng, T_world_source, noise=0.2)
    T_true = geo.inv(T_world_target) @ T_world_source
    S, Pfit = build_surface(Pt), Ps[::2]
    # the axis (world y) as a source-frame horizontal direction
    u = (T_world_source[:3, :3].T @ np.array([0.0, 1.0, 0.0]))[:2]
    level = shift_resolution(S, Pfit, T_true, u, up_target=T_world_target[2, :3])
    tilted = shift_resolution(S, Pfit, T_true, u)
    assert abs(level.direction @ T_world_target[2, :3]) < 1e-12 and math.isinf(level.resolved_m), level
    assert tilted.resolved_m <= 4.0, tilted


def test_an_empty_shift_list_with_the_test_on_is_a_config_error_naming_the_key():
    with pytest.raises(ConfigError, match=r"verification\.resolution_shifts_m: empty"):
        from_dict(DetectionConfig, {"verification": {"resolution_min_z": 3.0, "resolution_shifts_m": []}})
    assert from_dict(DetectionConfig, {"verification": {"resolution_shifts_m": []}}).verification.resolution_min_z == 0
