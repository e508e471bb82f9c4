"""The trailer on the two-post rig: the paper's pitch-plane body with the
middle and rear unsprung masses on their tyres over the posts and the front
axle on the fixed stand, as frequency responses.

The paper's model (:mod:`rigctl.vehicle.model`) drives the suspensions
directly at the axles. On the rig each post moves a wheel through a tyre
(``tyre_stiffness_n_m``, ``tyre_damping_n_s_m``) under an unsprung mass,
which shifts the body modes by ~10% on the default trailer (the tyre is
only ~4 times stiffer than the suspension) and adds the wheel-hop modes.
This model is what the ``model`` drive update (:mod:`rigctl.iteration.model_step`)
needs: the deflections' response to a post displacement and to a force pair
acting inside a suspension (body and axle pulled together), through which a
nonlinear spring acts.

Degrees of freedom (deviations from the static equilibrium, up positive)
``q = [x, L*theta, w_2, w_3]``: body bounce at the Cg, pitch times the
wheelbase, the middle and rear axles; the front axle stands still.
Deflections ``d_i = x + s_i L theta - w_i`` (extension positive,
``s = (-alpha, beta, gamma)``, ``w_1 = 0``), i.e. ``d = S q``. A suspension
carries the tension ``T_i = (k_i + j w c_i) d_i + n_i`` (``c_i = lambda k_i``;
``n_i`` whatever a linear spring and damper do not explain), which pulls the
body down and the axle up; a tyre pushes its axle with
``(kt_j + j w ct_j)(a_j - w_j)`` from the post displacement ``a_j``::

    [-w^2 M + S^T Z S + Zt] q = Bt a - S^T n

so ``P = S D^-1 Bt`` (deflections per post displacement) and
``G = -S D^-1 S^T`` (deflections per tension; symmetric, by reciprocity).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rigctl.errors import ModelError

__all__ = ["RigVehicleModel"]


@dataclass(frozen=True)
class RigVehicleModel:
    """Linear model of the trailer on the rig (SI units).

    Attributes
    ----------
    mass_kg : float
        Sprung mass m (kg).
    inertia_ratio : float
        ``I_r = I / (m L^2)``.
    lever : numpy.ndarray, shape (3,)
        ``s = (-alpha, beta, gamma)``.
    spring_n_m : numpy.ndarray, shape (3,)
        Suspension stiffness (N/m), front/middle/rear.
    damping_lambda_s : float
        ``lambda = c_i / k_i`` (s).
    unsprung_kg, tyre_n_m, tyre_n_s_m : numpy.ndarray, shape (2,)
        Middle and rear unsprung mass (kg), tyre stiffness (N/m) and damping
        (N s/m).
    """

    mass_kg: float
    inertia_ratio: float
    lever: np.ndarray
    spring_n_m: np.ndarray
    damping_lambda_s: float
    unsprung_kg: np.ndarray
    tyre_n_m: np.ndarray
    tyre_n_s_m: np.ndarray

    @classmethod
    def from_config(cls, vehicle: Any) -> RigVehicleModel:
        """From a :class:`rigctl.config.VehicleConfig`.

        Raises
        ------
        ModelError
            When the vehicle has no unsprung masses or tyres for the middle
            and rear axles (the axles on the posts).
        """
        mu, kt = vehicle.unsprung_mass_kg, vehicle.tyre_stiffness_n_m
        if mu is None or kt is None or not (min(mu[1:]) > 0 and min(kt[1:]) > 0):
            raise ModelError(
                f"vehicle {vehicle.name!r}: the model of the trailer on the rig needs "
                f"unsprung_mass_kg and tyre_stiffness_n_m > 0 for the middle and rear axles "
                f"(got {mu} and {kt})"
            )
        ct = vehicle.tyre_damping_n_s_m or (0.0, 0.0, 0.0)
        return cls(
            mass_kg=float(vehicle.mass_kg),
            inertia_ratio=float(vehicle.inertia_ratio),
            lever=np.array([-vehicle.alpha, vehicle.beta, vehicle.gamma], dtype=float),
            spring_n_m=vehicle.mass_kg * np.asarray(vehicle.stiffness_per_mass, dtype=float),
            damping_lambda_s=float(vehicle.damping_lambda_s),
            unsprung_kg=np.asarray(mu[1:], dtype=float),
            tyre_n_m=np.asarray(kt[1:], dtype=float),
            tyre_n_s_m=np.asarray(ct[1:], dtype=float),
        )

    @property
    def selection(self) -> np.ndarray:
        """``S`` (3, 4): deflections from ``q``."""
        s = np.zeros((3, 4))
        s[:, 0] = 1.0
        s[:, 1] = self.lever
        s[1, 2] = s[2, 3] = -1.0
        return s

    def _solve(self, freq_hz: Any, rhs: np.ndarray) -> np.ndarray:
        """``S D^-1 rhs`` per frequency; rhs (4, n_in, n_f) or (4, n_in)."""
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        if f.ndim != 1 or not np.all(np.isfinite(f)) or np.any(f < 0):
            raise ModelError("frequencies must be a 1-D array of finite values >= 0 Hz")
        w = 2 * np.pi * f
        s_mat = self.selection
        z = self.spring_n_m[:, None] * (1 + 1j * w[None, :] * self.damping_lambda_s)  # (3, f)
        d = np.einsum("ia,if,ib->fab", s_mat, z, s_mat)
        m = np.array([self.mass_kg, self.mass_kg * self.inertia_ratio, *self.unsprung_kg])
        d -= (w**2)[:, None, None] * np.diag(m)[None]
        zt = self.tyre_n_m[None, :] + 1j * w[:, None] * self.tyre_n_s_m[None, :]  # (f, 2)
        d[:, 2, 2] += zt[:, 0]
        d[:, 3, 3] += zt[:, 1]
        b = rhs if rhs.ndim == 3 else np.broadcast_to(rhs[:, :, None], (*rhs.shape, f.size))
        x = np.linalg.solve(d, b.transpose(2, 0, 1))  # (f, 4, n_in)
        return np.einsum("oa,fai->oif", s_mat, x)

    def post_response(self, freq_hz: Any) -> np.ndarray:
        """Deflections per post displacement, ``(3, 2, n_f)`` (m/m).

        Rows front/middle/rear deflection, columns middle/rear post.
        """
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        w = 2 * np.pi * f
        bt = np.zeros((4, 2, f.size), dtype=complex)
        bt[2, 0] = self.tyre_n_m[0] + 1j * w * self.tyre_n_s_m[0]
        bt[3, 1] = self.tyre_n_m[1] + 1j * w * self.tyre_n_s_m[1]
        return self._solve(f, bt)

    def tension_response(self, freq_hz: Any) -> np.ndarray:
        """Deflections per suspension tension, ``(3, 3, n_f)`` (m/N).

        Column ``i`` is the response to a force pair of 1 N inside
        suspension ``i`` that pulls body and axle together (a tension, as a
        hardening spring adds when extended); symmetric by reciprocity.
        """
        return self._solve(freq_hz, -self.selection.T.astype(complex))
