"""Frequency responses of the pitch-plane model, vectorised over frequency.

All functions take a :class:`rigctl.vehicle.model.PitchPlaneModel`, a
frequency vector in Hz (scalar or 1-D, finite, >= 0, not empty) and, where a
road speed matters, a speed in m/s (scalar, or a 1-D array that adds a
leading speed axis to the result). Results are complex.

Physical route (the project's): at each angular frequency ``w``::

    (-w^2 M + (1 + j w lambda) K) q = (1 + j w lambda) W u,   X = S q - u

solved for all frequencies at once (batched 2x2 solves). Road case
(EQs 13-17): ``u = X_F [1, e^{j phi_1}, e^{j phi_2}]`` with the wheelbase
phases ``phi_1 = -w (alpha+beta) L / v`` and ``phi_2 = -w (alpha+gamma) L / v``.
Laboratory case (EQs 18-25): front axle on the fixed stand, ``X_F = 0``.

:func:`road_deflections_modal` and :func:`lab_response_modal` compute the
same quantities through the paper's normal coordinates (EQ 15, the
corrected EQ 16, EQ 17, EQs 24-25); they exist as a second, independent
computation and raise :class:`ModelError` where the modal route is singular
(coincident modes).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import numpy as np

from rigctl.errors import ModelError

if TYPE_CHECKING:  # pragma: no cover
    from rigctl.vehicle.model import PitchPlaneModel

__all__ = [
    "MATCHES",
    "SINGULAR_CONDITION",
    "as_frequency_hz",
    "as_speed_m_s",
    "lab_response",
    "lab_response_modal",
    "road_deflections",
    "road_deflections_modal",
    "road_wheel_inputs",
    "shaker_transfer",
    "shakers_from_deflections",
    "wheel_to_deflection",
]

#: Response-matching options of :func:`shaker_transfer`.
MATCHES = ("x2x3", "x1", "x2", "x3")

#: Condition number above which :func:`shakers_from_deflections` treats the
#: laboratory response as singular.
SINGULAR_CONDITION = 1e10

#: The 0 Hz value of the x2x3 transfer function is its limit, evaluated at
#: this fraction of the lowest natural frequency (the real part: the error is
#: of order this fraction squared).
_DC_LIMIT_FRACTION = 1e-4


def as_frequency_hz(freq_hz: Any) -> np.ndarray:
    """Validate a frequency vector (Hz): 1-D, not empty, finite, >= 0."""
    try:
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    except (TypeError, ValueError):
        raise ModelError(f"frequencies must be numbers in Hz, got {freq_hz!r}") from None
    if f.ndim != 1:
        raise ModelError(f"frequencies must be a 1-D vector (Hz), got shape {f.shape}")
    if f.size == 0:
        raise ModelError("frequency vector is empty: give at least one frequency (Hz)")
    if not np.isfinite(f).all():
        raise ModelError(f"frequencies must be finite, got {f[~np.isfinite(f)][0]} Hz")
    if (f < 0).any():
        raise ModelError(f"frequencies must be >= 0 Hz, got {f[f < 0][0]} Hz")
    return f


def as_speed_m_s(speed_m_s: Any) -> np.ndarray:
    """Validate a road speed (m/s): scalar or 1-D, finite and > 0."""
    try:
        v = np.asarray(speed_m_s, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(f"speed must be a number in m/s, got {speed_m_s!r}") from None
    if v.ndim > 1 or v.size == 0:
        raise ModelError(f"speed must be a scalar or a 1-D vector (m/s), got shape {v.shape}")
    if not np.isfinite(v).all() or (v <= 0).any():
        bad = v[~(np.isfinite(v) & (v > 0))].ravel()[0]
        raise ModelError(f"speed must be finite and > 0 m/s, got {bad} m/s")
    return v


def _omega(freq_hz: Any) -> np.ndarray:
    return 2.0 * np.pi * as_frequency_hz(freq_hz)


def _deflection_per_wheel(model: PitchPlaneModel, w: np.ndarray) -> np.ndarray:
    """``X`` per unit wheel input, shape (3, 3, n_f).

    The 2x2 solve is written out (Cramer's rule on whole frequency vectors),
    about ten times faster than a batched ``numpy.linalg.solve`` of 2x2
    systems; the determinant only vanishes at an undamped resonance.
    """
    lam = model.params.damping_lambda_s
    c = 1.0 + 1j * w * lam
    w2 = w * w
    K, M, W, s = model.K, model.M, model.W, model.S[:, 1]
    a00 = c * K[0, 0] - w2 * M[0, 0]
    a01 = c * K[0, 1]
    a11 = c * K[1, 1] - w2 * M[1, 1]
    det = a00 * a11 - a01 * a01
    if not det.all():
        f = w[np.argmin(np.abs(det))] / (2 * np.pi)
        raise ModelError(
            f"the undamped model (damping_lambda_s = 0) has an infinite response at its "
            f"natural frequency {f:.6g} Hz; leave that frequency out or add damping"
        )
    scale = c / det
    # body response q = [x, L theta] per unit input j: (2, 3, n_f)
    x = scale * (a11 * W[0][:, None] - a01 * W[1][:, None])
    lt = scale * (a00 * W[1][:, None] - a01 * W[0][:, None])
    G = x[None, :, :] + s[:, None, None] * lt[None, :, :]
    G[np.arange(3), np.arange(3)] -= 1.0
    return G


def wheel_to_deflection(model: PitchPlaneModel, freq_hz: Any) -> np.ndarray:
    """Suspension deflections per unit wheel input.

    Parameters
    ----------
    model : PitchPlaneModel
    freq_hz : array_like
        Frequencies (Hz).

    Returns
    -------
    ndarray, complex, shape (3, 3, n_f)
        ``G[i, j, :]``: deflection ``X_{i+1}`` (m) per unit displacement (m)
        of wheel input ``j`` (0 front ``X_F``, 1 middle ``Y_F``, 2 rear ``Z_F``).
    """
    return _deflection_per_wheel(model, _omega(freq_hz))


def road_wheel_inputs(model: PitchPlaneModel, freq_hz: Any, speed_m_s: Any) -> np.ndarray:
    """Wheel inputs ``[1, e^{j phi_1}, e^{j phi_2}]`` per unit road elevation
    at the front wheel (EQ 13), shape (3, n_f), or (n_s, 3, n_f) for a speed
    vector."""
    w = _omega(freq_hz)
    v = as_speed_m_s(speed_m_s)
    p = model.params
    delays = np.array([0.0, p.alpha + p.beta, p.alpha + p.gamma]) * p.wheelbase_m
    tau = delays[None, :, None] / np.atleast_1d(v)[:, None, None]  # (n_s, 3, 1) s
    u = np.exp(-1j * w[None, None, :] * tau)
    return u[0] if v.ndim == 0 else u


def road_deflections(model: PitchPlaneModel, freq_hz: Any, speed_m_s: Any) -> np.ndarray:
    """Suspension deflections on the road per unit front-wheel road elevation.

    Parameters
    ----------
    model : PitchPlaneModel
    freq_hz : array_like
        Frequencies (Hz).
    speed_m_s : float or array_like
        Vehicle speed (m/s), > 0.

    Returns
    -------
    ndarray, complex, shape (3, n_f) (or (n_s, 3, n_f) for a speed vector)
        ``X_1/X_F, X_2/X_F, X_3/X_F`` (EQs 15-17, solved from M, C, K).
    """
    w = _omega(freq_hz)
    G = _deflection_per_wheel(model, w)  # (3, 3, n_f)
    u = road_wheel_inputs(model, freq_hz, speed_m_s)
    return _apply(G, u)


def _apply(G: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``G (3, 3, n_f)`` times inputs ``u (..., 3, n_f)`` per frequency."""
    # sum() starts from int 0, but three array terms make an array.
    return cast(np.ndarray, sum(G[:, j] * u[..., None, j, :] for j in range(3)))


def lab_response(model: PitchPlaneModel, freq_hz: Any) -> np.ndarray:
    """Laboratory response: ``[X_2, X_3]`` from the shaker displacements
    ``[Y_F, Z_F]`` with the front axle on the fixed stand (EQ 24).

    Returns
    -------
    ndarray, complex, shape (2, 2, n_f)
        ``G_lab[i, j]``: deflection (m) at the middle (i=0) / rear (i=1) axle
        per unit displacement (m) of the middle (j=0) / rear (j=1) shaker.
    """
    return wheel_to_deflection(model, freq_hz)[1:, 1:]


def shakers_from_deflections(model: PitchPlaneModel, freq_hz: Any) -> np.ndarray:
    """The shaker displacements that produce given middle and rear
    deflections (the paper's "calculating excitation from response"): the
    per-frequency inverse of :func:`lab_response`, shape (2, 2, n_f).

    At 0 Hz the laboratory response is singular: a rigid rotation of the
    body about the front stand (``Y_F : Z_F = (alpha + beta) : 1``) deflects
    no spring. There (and wherever the condition number exceeds
    :data:`SINGULAR_CONDITION`) the minimum-norm pseudo-inverse is returned,
    which adds no such rotation.
    """
    G = np.moveaxis(lab_response(model, freq_hz), -1, 0)
    cond = np.linalg.cond(G)
    singular = ~(cond < SINGULAR_CONDITION)
    inv = np.empty_like(G)
    if (~singular).any():
        inv[~singular] = np.linalg.inv(G[~singular])
    if singular.any():
        inv[singular] = np.linalg.pinv(G[singular], rcond=1.0 / SINGULAR_CONDITION)
    return np.moveaxis(inv, 0, -1)


def shaker_transfer(
    model: PitchPlaneModel, freq_hz: Any, speed_m_s: Any, match: str = "x2x3"
) -> np.ndarray:
    """Road-to-shaker transfer functions ``Y_F/X_F`` and ``Z_F/X_F``.

    Parameters
    ----------
    model : PitchPlaneModel
    freq_hz : array_like
        Frequencies (Hz).
    speed_m_s : float or array_like
        Road speed (m/s), > 0.
    match : {"x2x3", "x1", "x2", "x3"}
        ``x2x3``: independent middle and rear shakers reproducing the road
        deflections ``X_2`` and ``X_3`` (solve ``G_lab [Y_F, Z_F] = [X_2, X_3]``
        per frequency, EQ 24; at 0 Hz, where the laboratory response is
        singular, the limit f -> 0 is returned). ``x1``/``x2``/``x3``: one
        excitation on both shakers, the rear the middle delayed by
        ``(gamma - beta) L / v``, scaled to reproduce one deflection
        (EQs 20-22, with the corrected EQ 22).

    Returns
    -------
    ndarray, complex, shape (2, n_f) (or (n_s, 2, n_f) for a speed vector)
        Row 0 the middle shaker, row 1 the rear shaker, per unit road
        elevation at the front wheel, both as functions of time (the
        wheelbase delay included).
    """
    if match not in MATCHES:
        raise ModelError(f"match must be one of {', '.join(MATCHES)}, got {match!r}")
    w = _omega(freq_hz)
    v = as_speed_m_s(speed_m_s)
    dc = w == 0
    if dc.any() and match == "x2x3":
        # G_lab(0) is singular (rigid rotation about the front stand); the
        # transfer function is continuous there, so take its limit
        w = np.where(dc, _DC_LIMIT_FRACTION * 2 * np.pi * model.modes().frequencies_hz[0], w)
    G = _deflection_per_wheel(model, w)  # (3, 3, n_f)
    road = _apply(G, road_wheel_inputs(model, w / (2 * np.pi), v.reshape(-1)))  # (n_s, 3, n_f)
    if match == "x2x3":
        l00, l01, l10, l11 = G[1, 1], G[1, 2], G[2, 1], G[2, 2]
        det = l00 * l11 - l01 * l10
        middle = (l11 * road[:, 1] - l01 * road[:, 2]) / det
        rear = (l00 * road[:, 2] - l10 * road[:, 1]) / det
        out = np.stack([middle, rear], axis=1)  # (n_s, 2, n_f)
        if dc.any():
            out[..., dc] = out[..., dc].real
    else:
        i = MATCHES.index(match) - 1
        p = model.params
        lag = (p.gamma - p.beta) * p.wheelbase_m / v.reshape(-1, 1)  # (n_s, 1) s
        delay = np.exp(-1j * w[None, :] * lag)  # (n_s, n_f)
        gain = G[i, 1][None, :] + G[i, 2][None, :] * delay
        peak = np.abs(gain).max()
        if (np.abs(gain) <= 1e-12 * peak).any():
            f = as_frequency_hz(freq_hz)[np.argmax((np.abs(gain) <= 1e-12 * peak).any(axis=0))]
            raise ModelError(
                f"match={match!r}: the delayed laboratory excitation does not move X_{i + 1} "
                f"at {f} Hz, so no shaker amplitude reproduces it"
            )
        middle = road[:, i] / gain
        out = np.stack([middle, middle * delay], axis=1)
    return out[0] if v.ndim == 0 else out


# -- the paper's modal route (a second computation, for checks) ------------------------


def _modal_terms(model: PitchPlaneModel, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``p_i`` and the modal denominators ``(w_i^2 - w^2) + 2 j w w_i xi_i``
    (EQ 15), shape (2,) and (2, n_f); ModelError where p_i is undefined."""
    modes = model.modes()
    if modes.p is None:
        raise ModelError(f"the paper's modal route is singular here: {modes.p_undefined_reason}")
    wi = 2.0 * np.pi * modes.frequencies_hz
    zeta = modes.damping_ratios
    den = (wi[:, None] ** 2 - w[None, :] ** 2) + 2j * w[None, :] * (wi * zeta)[:, None]
    return modes.p, den


def _deflections_from_normal(
    model: PitchPlaneModel, p: np.ndarray, y: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Corrected EQ 16 then EQ 17: normal coordinates ``y`` (2, n_f) and wheel
    inputs ``u`` (3, n_f) to deflections (3, n_f)."""
    T = np.array([[1.0, -1.0], [-p[1], p[0]]]) / (p[0] - p[1])
    q = T @ y
    return model.S @ q - u


def road_deflections_modal(model: PitchPlaneModel, freq_hz: Any, speed_m_s: float) -> np.ndarray:
    """:func:`road_deflections` through the paper's normal coordinates
    (EQ 15, corrected EQ 16, EQ 17), shape (3, n_f). Raises ModelError for
    coincident modes."""
    w = _omega(freq_hz)
    p, den = _modal_terms(model, w)
    u = road_wheel_inputs(model, freq_hz, float(speed_m_s))  # (3, n_f)
    k = np.asarray(model.params.stiffness_per_mass)
    s = np.asarray(model.params.axle_offsets)
    ir = model.params.inertia_ratio
    lam = model.params.damping_lambda_s
    weights = (p[:, None] + s[None, :] / ir) * k[None, :]  # (2, 3)
    y = (1.0 + 1j * w * lam) * (weights @ u) / den
    return _deflections_from_normal(model, p, y, u)


def lab_response_modal(model: PitchPlaneModel, freq_hz: Any) -> np.ndarray:
    """:func:`lab_response` through EQs 24-25 (with ``I_r`` for the
    misprinted ``L_r``), shape (2, 2, n_f). Raises ModelError for coincident
    modes."""
    w = _omega(freq_hz)
    p, den = _modal_terms(model, w)
    k = np.asarray(model.params.stiffness_per_mass)
    pr = model.params
    factor = 1.0 + 1j * w * pr.damping_lambda_s
    psi = factor * (p[:, None] + pr.beta / pr.inertia_ratio) * k[1] / den  # (2, n_f)
    omg = factor * (p[:, None] + pr.gamma / pr.inertia_ratio) * k[2] / den
    T = np.array([[1.0, -1.0], [-p[1], p[0]]]) / (p[0] - p[1])
    A = np.array([[1.0, pr.beta], [1.0, pr.gamma]]) @ T  # (2, 2)
    modal = np.stack([np.stack([psi[0], omg[0]]), np.stack([psi[1], omg[1]])])  # (2, 2, n_f)
    return np.einsum("ij,jkf->ikf", A, modal) - np.eye(2)[:, :, None]
