"""The systematic part of DVL/INS dead reckoning, estimated in the pose graph: one bias per mission.

A random-walk DR model (independent noise per segment) cannot explain the errors that dominate DVL navigation: a
DVL scale factor s (sound speed, mounting), a course bias b (DVL-to-heading misalignment, compass bias) and a
constant drift c of the integrated position (m/s, world frame: a current on an unaided segment). They are the same
for every segment, so a few loop closures observe them and the correction reaches the whole mission, not only the
segments between the closure's ends (measured on a simulated low-relief repeat survey: with the closures at their
true poses, ATE 6.7 m DR -> 8.2 m without the bias, 2.6 m with it).

Model of one DR increment Z = T_odom_i^-1 T_odom_j (translation t in frame i, DR heading psi_i, duration dt):
the true increment has the rotation of Z and the translation ``Rz(-b) (t - Rz(-psi_i) c dt) / (1 + s)`` (x, y; z
as measured). Bias vector (s, b rad, cx, cy m/s), a zero-mean prior per mission.

With a correlation time tau (``dr_bias_correlation_s``) the bias is a first-order Gauss-Markov process instead of a
constant: one variable per block of tau / BLOCKS_PER_TAU seconds, b_k+1 = a b_k + w, a = exp(-block / tau), w
with variance (1 - a^2) sigma^2 (stationary: every block keeps the prior sigma). Closures then correct the bias
where they observe it, and its estimate decays back to zero over about tau away from them: a few closures clustered
in one part of the mission no longer extrapolate a scale factor into the whole of it (measured: backend docs).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import gtsam
import numpy as np

_S = np.array([[0.0, -1.0], [1.0, 0.0]])  # d/da Rz(a) = S Rz(a) (2-D)


class DrBias(NamedTuple):
    scale: float  # DVL scale factor error (0.01 = DR travels 1 % too far)
    course_rad: float  # DR course rotated by this from the true one (counter-clockwise, ENU)
    drift_mps: tuple[float, float]  # constant DR position drift (x, y), world (odom) frame


BLOCKS_PER_TAU = 4  # Gauss-Markov bias: variables per correlation time
_BLOCKS = 1_000_000  # bias keys: mission * _BLOCKS + block


def bias_key(mission: int, block: int = 0) -> int:
    """gtsam key of a mission's bias (0: this mission; 1, 2, ...: prior maps in the order added), ``block``: its
    time block when the bias is a Gauss-Markov process (0 when constant)."""
    if not 0 <= block < _BLOCKS:
        raise ValueError(f"DR bias block {block} out of range [0, {_BLOCKS})")
    return gtsam.symbol("b", mission * _BLOCKS + block)


def markov_coefficient(block_s: float, correlation_s: float) -> float:
    """a = exp(-block / tau) of the bias's transition from one block to the next."""
    return math.exp(-block_s / correlation_s)


def bias_transition_factor(key_i: int, key_j: int, a: float, sigmas: np.ndarray) -> gtsam.CustomFactor:
    """b_j = a b_i + w, w ~ N(0, (1 - a^2) diag(sigmas^2)): the stationary first-order Gauss-Markov step."""
    if not 0.0 <= a < 1.0:
        raise ValueError(f"Gauss-Markov coefficient must be in [0, 1), got {a}")
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, dtype=float) * math.sqrt(1.0 - a * a))
    eye = np.eye(4)

    def error(this, values: gtsam.Values, H) -> np.ndarray:
        if H is not None:
            H[0] = -a * eye
            H[1] = eye
        return values.atVector(key_j) - a * values.atVector(key_i)

    return gtsam.CustomFactor(noise, [key_i, key_j], error)


def _rz2(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def corrected_increment(Z: np.ndarray, yaw_i: float, dt_s: float, bias) -> tuple[np.ndarray, np.ndarray]:
    """(the true increment (4, 4) under ``bias`` = (s, b, cx, cy), d translation / d bias (3, 4)).

    ``Z``: DR increment T_odom_i^-1 T_odom_j; ``yaw_i``: DR heading at i (rad); ``dt_s``: its duration."""
    s, b, cx, cy = (float(v) for v in bias)
    t = np.asarray(Z, dtype=float)[:3, 3]
    R_b = _rz2(-b)
    R_c = _rz2(-yaw_i) * dt_s
    u = t[:2] - R_c @ np.array([cx, cy])
    t2 = R_b @ u / (1.0 + s)
    J = np.zeros((3, 4))
    J[:2, 0] = -t2 / (1.0 + s)
    J[:2, 1] = -_S @ t2
    J[:2, 2:] = -(R_b @ R_c) / (1.0 + s)
    Zc = np.array(Z, dtype=float)
    Zc[:2, 3] = t2
    return Zc, J


def increment_error(Zc: np.ndarray, T_i: np.ndarray, T_j: np.ndarray) -> np.ndarray:
    """Reference twin of the factor's error (gtsam order: rotation, translation): Log(Zc^-1 T_i^-1 T_j)."""
    return gtsam.Pose3(Zc).localCoordinates(gtsam.Pose3(T_i).between(gtsam.Pose3(T_j)))


def dr_bias_factor(key_i: int, key_j: int, key_b: int, Z: np.ndarray, yaw_i: float, dt_s: float,
                   noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Between-factor of a DR increment whose measurement depends on the mission's bias (exact Jacobians).
    The corrected increment is :func:`corrected_increment` in scalar arithmetic (it runs at every relinearisation;
    the test compares the two)."""
    Zc = np.array(Z, dtype=float)
    R_T = Zc[:3, :3].T.copy()
    t0, t1 = float(Zc[0, 3]), float(Zc[1, 3])
    cy, sy = math.cos(yaw_i) * dt_s, math.sin(yaw_i) * dt_s
    Ad = np.zeros((6, 4))  # d xi / d bias: [0; R^T J], J's x-y rows filled below

    def error(this, values: gtsam.Values, H) -> np.ndarray:
        X_i, X_j = values.atPose3(key_i), values.atPose3(key_j)
        s, b, c0, c1 = values.atVector(key_b)
        k = 1.0 / (1.0 + s)
        u0, u1 = t0 - (cy * c0 + sy * c1), t1 - (-sy * c0 + cy * c1)  # t - Rz(-yaw) c dt
        cb, sb = math.cos(b), math.sin(b)
        x, y = k * (cb * u0 + sb * u1), k * (-sb * u0 + cb * u1)  # Rz(-b) u / (1 + s)
        Zc[0, 3], Zc[1, 3] = x, y
        Zp = gtsam.Pose3(Zc)
        Hi, Hj = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
        E = Zp.between(X_i.between(X_j, Hi, Hj))
        Hlog = np.zeros((6, 6), order="F")
        e = gtsam.Pose3.Logmap(E, Hlog)
        if H is not None:
            H[0] = Hlog @ Hi
            H[1] = Hlog @ Hj
            ca, sa = math.cos(b + yaw_i) * dt_s * k, math.sin(b + yaw_i) * dt_s * k
            J = np.array([[-k * x, y, -ca, -sa], [-k * y, -x, sa, -ca]])  # d (x, y) / d (s, b, cx, cy)
            Ad[3:] = R_T[:, :2] @ J
            # Zc(bias + d) = Zc Exp([0; R^T J d]) -> E = Exp(-[0; R^T J d]) E
            H[2] = -Hlog @ E.inverse().AdjointMap() @ Ad
        return e

    return gtsam.CustomFactor(noise, [key_i, key_j, key_b], error)


def distortion_drift_gain(yaw_source: float, speed_source: float, yaw_target: float, speed_target: float,
                          max_gain_s: float = 3.0) -> np.ndarray | None:
    """(2, 2) d(shear, stretch) / d(cx, cy) of a pair's distortion measurement: what the constant drift c adds.

    A submap of DR heading psi flown at speed u is sheared by b + (Rz(-psi) c)_y / u and stretched by
    s + (Rz(-psi) c)_x / u: the drift is a lateral / along-track velocity error that depends on the heading. The
    refinement fits one (shear, stretch) to both submaps; its traceless strain turns with twice the heading, so,
    with w = stretch + i shear and e = exp(2 i psi), the common fit is w = (w_s e_s - w_t e_t) / (e_s - e_t): the
    bias's s + i b plus (cx + i cy) G, G = (exp(i psi_s) / u_s - exp(i psi_t) / u_t) / (e_s - e_t). First order
    and not exact: the isotropic part of the two submaps' difference, which no common distortion explains, leaks
    into the fit as the relief's slopes weight it (test_verification_registration: two thirds explained). None when
    |G| u exceeds ``max_gain_s`` (a pair within ~20 deg of anti-parallel: the drift's shear cancels there and
    the fit's common value is ill-defined)."""
    u_s, u_t = float(speed_source), float(speed_target)
    if not (u_s > 0.0 and u_t > 0.0 and math.isfinite(u_s) and math.isfinite(u_t)):
        return None
    den = np.exp(2j * yaw_source) - np.exp(2j * yaw_target)
    num = np.exp(1j * yaw_source) / u_s - np.exp(1j * yaw_target) / u_t
    if abs(num) * 0.5 * (u_s + u_t) > max_gain_s * abs(den):
        return None
    G = num / den
    return np.array([[G.imag, G.real], [G.real, -G.imag]])


def distortion_error_key(mission: int = 0) -> int:
    """gtsam key of a mission's systematic distortion-measurement error (2: shear rad, stretch): one per mission."""
    return gtsam.symbol("e", mission)


def distortion_error_prior(key_e: int, sigmas) -> gtsam.PriorFactorVector:
    return gtsam.PriorFactorVector(key_e, np.zeros(2), gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, float)))


def distortion_bias_factor(key_b: int, distortion: np.ndarray, noise: gtsam.noiseModel.Base,
                           course_only: bool = False, drift_gain: np.ndarray | None = None,
                           key_e: int | None = None) -> gtsam.CustomFactor:
    """A loop closure's measurement of the bias from the submaps' DR distortion (verification/refine.py): the
    along-track shear and stretch that DR put into both submaps are the course bias b and the scale error s, plus
    the drift's share ``drift_gain`` @ (cx, cy) (:func:`distortion_drift_gain`; None: left out).
    ``distortion`` = (shear, stretch); error (predicted - measured), the shear's alone with ``course_only`` (``noise``
    of that dimension). They are what loop closures cannot see otherwise: a constant course bias and scale factor
    turn and stretch the whole DR trajectory about its start, which leaves every revisit consistent. ``key_e``: the
    mission's systematic measurement error (:func:`distortion_error_key`), added to the prediction: the relief
    biases every measurement of a mission alike, so many of them do not average it away."""
    shear, stretch = (float(v) for v in distortion)
    J = np.zeros((2, 4))
    J[0, 1] = 1.0  # bias vector (s, b, cx, cy)
    J[1, 0] = 1.0
    if drift_gain is not None:
        J[:, 2:] = np.asarray(drift_gain, dtype=float)
    z = np.array([shear, stretch])
    n = 1 if course_only else 2
    J, z = J[:n].copy(), z[:n]
    E = np.eye(2)[:n].copy()  # d error / d systematic error

    def error(this, values: gtsam.Values, H) -> np.ndarray:
        if H is not None:
            H[0] = J
            if key_e is not None:
                H[1] = E
        r = J @ values.atVector(key_b) - z
        return r if key_e is None else r + E @ values.atVector(key_e)

    return gtsam.CustomFactor(noise, [key_b] if key_e is None else [key_b, key_e], error)


def bias_sigmas(scale_sigma: float, course_sigma_deg: float, drift_sigma_mps: float) -> np.ndarray:
    """(4,) prior sigmas of (s, b rad, cx, cy)."""
    return np.array([scale_sigma, math.radians(course_sigma_deg), drift_sigma_mps, drift_sigma_mps])


def bias_prior(key_b: int, sigmas: np.ndarray) -> gtsam.PriorFactorVector:
    return gtsam.PriorFactorVector(key_b, np.zeros(4), gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, float)))


def read_bias(values: gtsam.Values, key_b: int) -> DrBias | None:
    if not values.exists(key_b):
        return None
    v = values.atVector(key_b)
    return DrBias(float(v[0]), float(v[1]), (float(v[2]), float(v[3])))


def bias_relative_covariance(T_odom_target: np.ndarray, T_odom_source: np.ndarray, dt_s: float,
                             sigmas: np.ndarray) -> np.ndarray:
    """(6, 6) covariance that the bias prior alone gives the relative pose T_target^-1 T_source (right perturbation,
    source frame): the DR displacement d between them and the time dt between them, first order,
    d_true = d - s d - b (z x d) - c dt."""
    d = np.asarray(T_odom_source, dtype=float)[:2, 3] - np.asarray(T_odom_target, dtype=float)[:2, 3]
    J = np.zeros((3, 4))
    J[:2, 0] = -d
    J[:2, 1] = -_S @ d
    J[:2, 2:] = -abs(float(dt_s)) * np.eye(2)
    Sb = np.diag(np.asarray(sigmas, dtype=float) ** 2)
    R_s = np.asarray(T_odom_source, dtype=float)[:3, :3]
    C = np.zeros((6, 6))
    C[:3, :3] = R_s.T @ J @ Sb @ J.T @ R_s
    return C
