"""The error budget of an iteration session: what the best drive's remaining
error is made of, per channel, as parts whose squares add up.

Why
    The judged figure counts the error in the error band only, and what is
    left there is not all the update's to remove. An operator needs to read
    which error is whose: how much lies outside the band (no update corrects
    it), how much is the rig's own repeatability (sensor noise, a rig that
    does not answer one drive twice the same way), how much the actuator
    limits cut off, how much sits where a tyre left its post, and what is
    left for more iterations.

Parts (mean squares of the best response's error ``e``, means removed; as
a % of the target's RMS, ``pct``, and as a share of the full mean square)
    ``below_band``, ``above_band``
        ``e``'s content below and above the error band: Parseval on the
        record's DFT (:func:`rigctl.dsp.metrics.band_split`), exact.
    ``repeatability``
        The floor a perfect drive would still leave: the best drive played
        once more, ``F^2 = ms(bandpass(r_1 - r_2)) / 2`` (two plays carry
        independent noise, their difference twice its power), capped at the
        in-band error. Not measured (0, ``measured`` False) without the
        second play.
    ``liftoff``
        The in-band error on the samples where a tyre was off its post
        (:func:`rigctl.iteration.liftoff.liftoff_mask`), less the floor's
        share of those samples.
    ``clipping``
        The in-band error along what the drive limits took away: ``p``, the
        FRF's prediction of the response to the clipped content (the
        unclipped drive minus the one played), band-passed, outside the
        lift-off samples; the error's projection on ``p``,
        ``a^2 ms(p)`` with ``a = <e, p> / <p, p>`` limited to [0, 1] (only
        what the clipped content would have removed, at most all of it).
    ``rest``
        The in-band error left: what further iterations could remove.

Where the parts overlap they are taken in that order, each at most what
the earlier ones left, so they add up exactly to the full mean square: the
floor first (noise is everywhere), then the lift-off samples (a time split,
orthogonal to the rest), then the clipping's projection (orthogonal when
``a`` is not limited).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from rigctl.dsp.metrics import band_pass, band_split

__all__ = ["PARTS", "budget_message", "error_budget"]

#: The parts of the budget, in the order they are taken.
PARTS = ("below_band", "above_band", "repeatability", "liftoff", "clipping", "rest")
#: How the parts are named to the operator.
LABELS = {
    "below_band": "below the band",
    "above_band": "above the band",
    "repeatability": "repeatability",
    "liftoff": "lift-off samples",
    "clipping": "drive-limit clipping",
    "rest": "rest",
}


def error_budget(
    target: np.ndarray,
    response: np.ndarray,
    names: Sequence[str],
    *,
    fs_hz: float,
    error_band_hz: Sequence[float],
    repeat: np.ndarray | None = None,
    clipped_change: np.ndarray | None = None,
    liftoff: np.ndarray | None = None,
) -> dict[str, dict[str, Any]]:
    """The budget of one response's error, per channel (module docstring).

    Parameters
    ----------
    target, response : numpy.ndarray, shape (n, n_channels)
        The target and the best response (zeroed at rest), channel units.
    names : sequence of str
        Channel names.
    fs_hz : float
        Sample rate (Hz).
    error_band_hz : (float, float)
        The band of the judged error (Hz).
    repeat : numpy.ndarray, shape (n, n_channels), optional
        The response of the same drive played once more.
    clipped_change : numpy.ndarray, shape (n, n_channels), optional
        The predicted response to the content the drive limits removed.
    liftoff : numpy.ndarray of bool, shape (n,), optional
        The lift-off samples.

    Returns
    -------
    dict
        Per channel: ``rms_error_full_pct``, ``rms_error_pct`` (in band),
        ``parts`` (per part: ``pct``, the RMS-equivalent % of the target's
        RMS, and ``share``, the fraction of the full mean square),
        ``repeat_measured`` and, when measured, ``repeat_full_pct`` (the
        full-band repeatability floor).
    """
    t = np.asarray(target, dtype=float)
    r = np.asarray(response, dtype=float)
    t = t - t.mean(axis=0)
    e = t - (r - r.mean(axis=0))
    n = e.shape[0]
    t_ms = np.mean(t**2, axis=0)
    below, inside, above = band_split(e, fs_hz, error_band_hz)
    eb = band_pass(e - e.mean(axis=0), fs_hz, error_band_hz)
    floor = np.zeros(e.shape[1])
    repeat_full = None
    if repeat is not None:
        diff = np.asarray(repeat, dtype=float) - r
        _, f_in, _ = band_split(diff, fs_hz, error_band_hz)
        floor = f_in / 2.0
        repeat_full = np.var(diff, axis=0) / 2.0
    mask = np.zeros(n, dtype=bool) if liftoff is None else np.asarray(liftoff, dtype=bool)
    frac = mask.mean()
    keep = ~mask
    p = None
    if clipped_change is not None:
        p = band_pass(np.asarray(clipped_change, dtype=float), fs_hz, error_band_hz)
        p[mask] = 0.0
    out: dict[str, dict[str, Any]] = {}
    for j, name in enumerate(names):
        left = float(inside[j])
        parts = {"below_band": float(below[j]), "above_band": float(above[j])}
        parts["repeatability"] = min(float(floor[j]), left)
        left -= parts["repeatability"]
        on_lift = float(np.sum(eb[mask, j] ** 2) / n)
        parts["liftoff"] = min(max(on_lift - float(floor[j]) * frac, 0.0), left)
        left -= parts["liftoff"]
        clip = 0.0
        if p is not None:
            pp = float(np.sum(p[:, j] ** 2))
            if pp > 0:
                a = float(np.clip(np.dot(eb[keep, j], p[keep, j]) / pp, 0.0, 1.0))
                clip = a * a * pp / n
        parts["clipping"] = min(clip, left)
        parts["rest"] = left - parts["clipping"]
        full = sum(parts.values())
        out[name] = {
            "rms_error_full_pct": float(100 * np.sqrt(full / t_ms[j])),
            "rms_error_pct": float(100 * np.sqrt(inside[j] / t_ms[j])),
            "parts": {
                k: {
                    "pct": float(100 * np.sqrt(v / t_ms[j])),
                    "share": float(v / full) if full > 0 else 0.0,
                }
                for k, v in parts.items()
            },
            "repeat_measured": repeat is not None,
        }
        if repeat_full is not None:
            out[name]["repeat_full_pct"] = float(100 * np.sqrt(repeat_full[j] / t_ms[j]))
    return out


def budget_message(budget: dict[str, dict[str, Any]], error_band_hz: Sequence[float]) -> list[str]:
    """One line per channel: each part's RMS-equivalent % and its share."""
    lines = []
    for name, b in budget.items():
        parts = []
        for k in PARTS:
            v = b["parts"][k]
            if k == "repeatability" and not b["repeat_measured"]:
                parts.append(f"{LABELS[k]} not measured")
                continue
            parts.append(f"{LABELS[k]} {v['pct']:.2f}% ({100 * v['share']:.0f}%)")
        lines.append(
            f"{name}: {b['rms_error_full_pct']:.2f}% full band, {b['rms_error_pct']:.2f}% in "
            f"{error_band_hz[0]:g}-{error_band_hz[1]:g} Hz = " + ", ".join(parts)
        )
    return lines
