"""Tyre lift-off: the samples of a response where a wheel left its post,
found from the load cells, and the error weight that leaves them out of the
drive correction.

Why
    A post can push a tyre but not pull it: when the wheel force under an
    actuator falls to zero the axle flies free, the suspension deflection no
    longer follows the drive, and every linear model of the rig (the FRF,
    its describing-function re-fit) is wrong there. On the default sim the
    shipped target asks the rear suspension for a 69 mm peak at t = 24.6 s
    that takes the rear wheel off its post for ~0.1 s; the update then pushes
    the post further down each iteration (-12 mm in the model drive, -51 mm
    after ten iterations), the landing grows harder, and the error around
    the event grew from 25% to 41% of the rear channel's squared error
    between iterations 5 and 8. With the lift-off samples left out of the
    correction the error elsewhere keeps falling (``tools/bench/iterate.py``).

What
    A wheel has lifted off where its load cell reads less than ``fraction``
    of its static load: the load read at rest by the session's zeroing
    (:mod:`rigctl.runtime.zeroing`) when given, else the record's mean (the static
    axle load on a rig at rest about it). Those
    samples, widened by ``margin_s`` either side, get weight 0, the rest 1,
    with the step smoothed over ``edge_s`` (a running mean), so the weighted
    error has no step of its own for the inverse filter to ring on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation, uniform_filter1d

from rigctl.errors import InputError
from rigctl.signals import TimeHistory

__all__ = ["LiftOff", "liftoff_mask", "liftoff_weight"]


@dataclass(frozen=True)
class LiftOff:
    """The lift-off events of one response.

    Attributes
    ----------
    channel : str
        The load cell.
    start_s : tuple of float
        Start time of each event (s, from the response's sample 0).
    duration_s : float
        Time below the threshold, all events together (s).
    threshold : float
        The load below which the wheel counts as lifted (channel unit).
    unit : str
        The channel's unit.
    """

    channel: str
    start_s: tuple[float, ...]
    duration_s: float
    threshold: float
    unit: str = ""

    def message(self, iteration: int) -> str:
        shown = ", ".join(f"{t:.2f}" for t in self.start_s[:6])
        more = f" and {len(self.start_s) - 6} more" if len(self.start_s) > 6 else ""
        return (
            f"iteration {iteration}: {self.channel} fell below {self.threshold:.4g}"
            f"{' ' + self.unit if self.unit else ''} (tyre off "
            f"the post) at t = {shown}{more} s ({len(self.start_s)} event"
            f"{'s' if len(self.start_s) != 1 else ''}, {self.duration_s:.3f} s in all); "
            "those samples are left out of the drive correction"
        )


def liftoff_mask(
    response: TimeHistory,
    load_channels: Sequence[str],
    *,
    fraction: float = 0.05,
    reference: Mapping[str, float] | None = None,
) -> tuple[np.ndarray | None, list[LiftOff]]:
    """The samples of a response where a wheel was off its post.

    Parameters
    ----------
    response : TimeHistory
        The measured response; load channels it lacks are skipped.
    load_channels : sequence of str
        The wheel-force channels (compression positive, N).
    fraction : float
        Lift-off threshold, a fraction of each channel's static load; 0 disables.
    reference : mapping of str to float, optional
        Static load per channel (N), e.g. read at rest; default the
        channel's mean over the record.

    Returns
    -------
    mask : numpy.ndarray of bool, shape (n,), or None
        True where a wheel had lifted; None when none did (or ``fraction`` is 0).
    events : list of LiftOff
        One entry per load channel with events.

    Raises
    ------
    InputError
        For a fraction outside [0, 1).
    """
    if not 0.0 <= fraction < 1.0:
        raise InputError(f"lift-off fraction must be in [0, 1), got {fraction!r}")
    if fraction == 0.0:
        return None, []
    fs = response.sample_rate
    n = response.samples.shape[0]
    lifted = np.zeros(n, dtype=bool)
    events: list[LiftOff] = []
    for name in load_channels:
        if name not in response.names:
            continue
        x = np.asarray(response[name], dtype=float)
        finite = np.isfinite(x)
        if not finite.any():
            continue
        static = (reference or {}).get(name)
        threshold = fraction * float(np.mean(x[finite]) if static is None else static)
        below = finite & (x < threshold)
        if not below.any():
            continue
        starts = np.flatnonzero(np.diff(np.concatenate(([False], below))).astype(bool) & below)
        unit = response.channels[response.names.index(name)].unit
        events.append(
            LiftOff(
                name, tuple(float(i / fs) for i in starts), float(below.sum() / fs), threshold, unit
            )
        )
        lifted |= below
    if not events:
        return None, []
    return lifted, events


def liftoff_weight(
    response: TimeHistory,
    load_channels: Sequence[str],
    *,
    fraction: float = 0.05,
    margin_s: float = 0.0,
    edge_s: float = 0.05,
    reference: Mapping[str, float] | None = None,
) -> tuple[np.ndarray | None, list[LiftOff]]:
    """The error weight of a response: 0 where a wheel was off its post.

    Parameters
    ----------
    response : TimeHistory
        The measured response; load channels it lacks are skipped.
    load_channels : sequence of str
        The wheel-force channels (compression positive, N).
    fraction : float
        Lift-off threshold, a fraction of each channel's static load; 0 disables.
    margin_s : float
        Samples this close (s) to a lift-off are left out too.
    edge_s : float
        Length (s) of the running mean that smooths the weight's steps.
    reference : mapping of str to float, optional
        Static load per channel (N); see :func:`liftoff_mask`.

    Returns
    -------
    weight : numpy.ndarray of shape (n,) or None
        None when no wheel lifted (or ``fraction`` is 0).
    events : list of LiftOff
        One entry per load channel with events.

    Raises
    ------
    InputError
        For a fraction outside [0, 1) or a negative margin or edge.
    """
    if not (margin_s >= 0 and edge_s >= 0):
        raise InputError(f"lift-off margin and edge must be >= 0 s, got {margin_s!r}, {edge_s!r}")
    lifted, events = liftoff_mask(response, load_channels, fraction=fraction, reference=reference)
    if lifted is None:
        return None, events
    fs = response.sample_rate
    m = round(margin_s * fs)
    if m > 0:
        lifted = binary_dilation(lifted, np.ones(2 * m + 1, dtype=bool))
    weight = 1.0 - lifted.astype(float)
    e = round(edge_s * fs)
    if e > 1:
        weight = uniform_filter1d(weight, e, mode="nearest")
    return weight, events
