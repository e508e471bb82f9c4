"""What the ``newton`` update's calibration found, and whether to trust it.

:class:`Calibration` is one fit of the vehicle model to the pairs
(:meth:`rigctl.iteration.updates.newton.NewtonModel.calibrate`);
:meth:`Calibration.problems` names what makes it untrustworthy for a model
step: a factor at its bound (the configured vehicle more than
:data:`FACTOR_BOUND` off, or the model lacking what the data show), a
non-physical spring (softening beyond :data:`SOFTENING_LIMIT`, or a tangent
stiffness that turns negative within the test's deflections), a fit residual
above a limit. :func:`suspension_lvdts` finds the rig's LVDT per suspension.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rigctl.errors import InputError
from rigctl.vehicle.params import AXLES

__all__ = [
    "AT_BOUND_RTOL",
    "FACTOR_BOUND",
    "FACTOR_NAMES",
    "FIT_BAND_HZ",
    "SOFTENING_LIMIT",
    "Calibration",
    "suspension_lvdts",
]

#: Band of the calibration fit (Hz): above it the wheel hop and the
#: actuator's own limits make the residual the model's least reliable part.
FIT_BAND_HZ = (0.3, 8.0)
#: Calibration factors stay within 1/FACTOR_BOUND .. FACTOR_BOUND.
FACTOR_BOUND = 1.5
#: The calibrated factors, in order.
FACTOR_NAMES = (
    "front stiffness",
    "middle stiffness",
    "rear stiffness",
    "I_r",
    "lambda",
    "tyre stiffness",
)
#: A factor this close (relative) to its bound counts as at the bound.
AT_BOUND_RTOL = 1e-3
#: A fitted spring softer than this fraction at its peak deflection
#: (``-c x_peak^2``) is non-physical: a suspension's spring hardens (air
#: springs and leaf springs alike). Noise leaves ``c`` a little below zero
#: for a linear spring (the sim without progression: a few m^-2, 1-2% at
#: 60 mm), well short of it.
SOFTENING_LIMIT = 0.05


def suspension_lvdts(lvdt_channels: Sequence[str]) -> tuple[str, str, str]:
    """The front, middle and rear LVDT channels among ``lvdt_channels``.

    A name that contains exactly one axle name ("front", "middle", "rear")
    is that axle's; the others take the remaining axles in order.

    Raises
    ------
    InputError
        When there are not exactly three LVDT channels.
    """
    names = list(lvdt_channels)
    if len(names) != 3:
        raise InputError(
            f"the newton update needs one LVDT per suspension (front, middle, rear); the rig "
            f"has {len(names)} LVDT channel(s): {', '.join(names) or 'none'}"
        )
    out: dict[int, str] = {}
    rest = []
    for n in names:
        hit = [i for i, a in enumerate(AXLES) if a in n.lower()]
        if len(hit) == 1 and hit[0] not in out:
            out[hit[0]] = n
        else:
            rest.append(n)
    free = [i for i in range(3) if i not in out]
    out.update(zip(free, rest, strict=True))
    return out[0], out[1], out[2]


@dataclass(frozen=True)
class Calibration:
    """One calibration of the model.

    Attributes
    ----------
    factors : tuple of float
        On the configured vehicle, in :data:`FACTOR_NAMES` order.
    hardening_per_m2 : tuple of float
        ``c_i`` (m^-2), front/middle/rear: extra tension ``k_i c_i x^3``.
    residual_pct : float
        ``|R - H D - G N| / |R|`` over the fit band and all pairs (%).
    n_pairs : int
    """

    factors: tuple[float, ...]
    hardening_per_m2: tuple[float, ...]
    residual_pct: float
    n_pairs: int

    def factors_at_bound(self) -> list[str]:
        """The factors at their bound (1/:data:`FACTOR_BOUND` or :data:`FACTOR_BOUND`)."""
        hi, lo = FACTOR_BOUND * (1 - AT_BOUND_RTOL), (1 + AT_BOUND_RTOL) / FACTOR_BOUND
        return [n for n, v in zip(FACTOR_NAMES, self.factors, strict=True) if v >= hi or v <= lo]

    def problems(self, peak_m: Sequence[float], *, residual_limit_pct: float) -> list[str]:
        """What makes this calibration untrustworthy for a model step.

        Parameters
        ----------
        peak_m : sequence of float
            Largest deflection (m, from ride height) of the front, middle and
            rear suspension in the test: where the spring law is judged.
        residual_limit_pct : float
            The largest acceptable fit residual (%).

        Returns
        -------
        list of str
            One phrase per problem (empty: trusted), naming the factors or
            springs and the figures.
        """
        out = []
        pinned = self.factors_at_bound()
        if pinned:
            vals = ", ".join(
                f"{n} x{v:.3f}"
                for n, v in zip(FACTOR_NAMES, self.factors, strict=True)
                if n in pinned
            )
            out.append(
                f"at the calibration bound (x{1 / FACTOR_BOUND:.3f}..x{FACTOR_BOUND:g} "
                f"of the configured vehicle): {vals}"
            )
        for axle, c, x in zip(AXLES, self.hardening_per_m2, peak_m, strict=True):
            cx2 = c * float(x) ** 2
            if 1 + 3 * cx2 <= 0:
                out.append(
                    f"negative stiffness: the {axle} spring's fitted law (c = {c:.0f} "
                    f"m^-2) has a negative tangent stiffness within its "
                    f"{1e3 * float(x):.0f} mm peak deflection"
                )
            elif cx2 < -SOFTENING_LIMIT:
                out.append(
                    f"negative hardening on the {axle} spring (c = {c:.0f} m^-2, "
                    f"{-100 * cx2:.0f}% softer at its {1e3 * float(x):.0f} mm peak; a "
                    f"suspension spring hardens)"
                )
        if self.residual_pct > residual_limit_pct:
            out.append(
                f"fit residual {self.residual_pct:.1f}% above the limit {residual_limit_pct:g}%"
            )
        return out

    def message(self, k: int) -> str:
        f = ", ".join(f"{n} x{v:.3f}" for n, v in zip(FACTOR_NAMES, self.factors, strict=True))
        c = "/".join(f"{v:.0f}" for v in self.hardening_per_m2)
        return (
            f"iteration {k}: vehicle model calibrated on {self.n_pairs} pair(s): {f}; "
            f"spring hardening c = {c} m^-2 (front/middle/rear); fit residual "
            f"{self.residual_pct:.1f}% of the response in {FIT_BAND_HZ[0]:g}-"
            f"{FIT_BAND_HZ[1]:g} Hz"
        )
