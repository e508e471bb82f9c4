"""The simulated rig's physics: the trailer (:mod:`drivers.sim.suspension`)
on two servohydraulic posts (:mod:`drivers.sim.actuator`), read by the
sensors of :mod:`drivers.sim.sensors`, with the faults of
:mod:`drivers.sim.faults`. No lifecycle here: :class:`drivers.sim.SimDriver`
wraps it.

Integration. The system is linear plus a few nonlinear forces, so it is
integrated as an exactly discretised linear system (matrix exponential,
zero-order hold on its inputs) whose inputs are the delayed position
commands and the nonlinear corrections: the suspension tension beyond
``k*d + c*dd``, the tyre force that lift-off removes, and the actuator
velocity beyond the linear valve flow (load-flow relation, velocity limit,
end stops, stall). The corrections are evaluated with plain floats from the
state at the start of each step and held over it. One step is a single
small matrix-vector product, which is what makes the Python loop fast
enough; with ``nonlinear = false`` every correction is zero and the result
is the exact sampled response of the linear system (up to the hard
actuator limits, which small motions never reach). The step is the sample
period, subdivided when the loop runs slower than ``internal_rate_hz``.

The inner loop of that integration is :mod:`drivers.sim.kernel`.

The vehicle simulated is the sim's truth (:func:`drivers.sim.suspension.truth_vehicle`):
the rig's configured vehicle unless ``driver.settings.vehicle`` changes it.

The state, the inputs and the equations are in :mod:`drivers.sim.linear`.
Speed: about 2.5 us per step on one core (a few hundred times real time at
1 kHz in blocks; see ``tools/bench/sim_speed.py``).

A sample's reading is the state at the start of its step (``time_s`` =
sample index / rate): an exchange reads the sensors, then applies the
setpoint, as a hardware cycle does.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from math import isfinite
from typing import Any

import numpy as np

from drivers.base import Status
from drivers.sim.actuator import loop_gain_for_bandwidth
from drivers.sim.corrections import check_corrections, loop_constants
from drivers.sim.faults import Fault, FaultSet
from drivers.sim.kernel import StepKernel
from drivers.sim.linear import INPUT_NAMES, POST_STATE, STATE_NAMES, linear_rig
from drivers.sim.sensors import SensorChain, resolve_quantities
from drivers.sim.settings import SimSettings, parse_settings
from drivers.sim.suspension import trailer_parameters, truth_vehicle
from rigctl.config import RigConfig
from rigctl.errors import DriverError

__all__ = ["INPUT_NAMES", "STATE_NAMES", "SimulatedRig"]

_NS, _NU = len(STATE_NAMES), len(INPUT_NAMES)
_A2 = POST_STATE
_OK = Status.OK
_SEGMENT = 4096  # samples per inner-loop call of run_block


class SimulatedRig(StepKernel):
    """The simulated two-post rig with its trailer.

    Parameters
    ----------
    rig : RigConfig
        Channels, actuators (two posts: middle then rear axle), vehicle, sample rate.
    settings : mapping or SimSettings, optional
        See :class:`drivers.sim.settings.SimSettings`; default ``rig.driver.settings``.

    Raises
    ------
    ConfigError
        Invalid settings, or a rig the simulation cannot represent.

    Attributes
    ----------
    vehicle : VehicleConfig
        The sim's truth: ``rig.vehicle`` unless ``settings.vehicle`` changes it.
    trailer : TrailerParameters
        Masses, stiffnesses (the damping scale applied) and the static
        equilibrium (static wheel loads) of the truth.
    platen_kg : tuple of 2 float
        Platen mass of the middle and rear post (kg).
    loop_gain : float
        Position-loop gain of the posts (1/s), from the bandwidth.
    a_cont, b_cont : numpy.ndarray
        The continuous linear model (see :mod:`drivers.sim.linear`).
    substeps : int
        Integration steps per sample (1 at 1 kHz and above).
    faults : FaultSet
        Armed faults.
    last_status : numpy.ndarray of int
        Per-sample status bits of the last :meth:`run_block`.

    Notes
    -----
    Interfaces: :meth:`run_block` (n samples, vectorised sensors),
    :meth:`exchange_one` (one sample, the drive loop's path), and
    :meth:`step` + :meth:`measure` (the CAN emulator's and simulated DAQ's
    path). All three give bit-identical readings for the same setpoints.
    """

    def __init__(
        self,
        rig: RigConfig,
        settings: Mapping[str, Any] | SimSettings | None = None,
    ) -> None:
        self.rig = rig
        self.settings = parse_settings(rig.driver.settings if settings is None else settings)
        self.quantities = resolve_quantities(rig, self.settings)
        self.sample_rate = float(rig.sample_rate_hz)
        self.period_s = 1.0 / self.sample_rate
        self.substeps = max(1, math.ceil(self.settings.internal_rate_hz / self.sample_rate - 1e-9))
        self.step_s = self.period_s / self.substeps
        self.n_channels = len(rig.channels)
        sus = self.settings.suspension
        self.vehicle = truth_vehicle(rig.vehicle, self.settings.vehicle)
        self.trailer = trailer_parameters(self.vehicle, damping_scale=sus.damping_scale)
        act = self.settings.actuator
        self.platen_kg = act.platen_masses_kg
        self.loop_gain = loop_gain_for_bandwidth(act)
        self.home_m = np.array([a.home_m for a in rig.actuators])
        self.end_stop_m = np.array([a.stroke_m + act.end_stop_margin_m for a in rig.actuators])
        self.velocity_limit_m_s = np.array([a.velocity_m_s for a in rig.actuators])
        self.delay_steps = round(act.delay_s / self.step_s)
        self.linear = linear_rig(
            self.trailer,
            act,
            loop_gain=self.loop_gain,
            step_s=self.step_s,
            quantities=self.quantities,
            home_m=self.home_m,
            platen_kg=self.platen_kg,
        )
        self.a_cont, self.b_cont = self.linear.a, self.linear.b
        self._g = self.linear.step
        self._cy = self.linear.readings
        self._y0 = self.linear.static
        check_corrections(self.settings, self.trailer, self.step_s)
        self._consts = loop_constants(
            self.settings,
            self.trailer,
            platen_kg=self.platen_kg,
            step_s=self.step_s,
            velocity_limit_m_s=self.velocity_limit_m_s,
            end_stop_m=self.end_stop_m,
        )
        self.reset()

    # -- state ----------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the static equilibrium at time 0: the trailer at rest on the
        posts at home, the settings' faults re-armed, injected ones removed,
        the noise generator re-seeded."""
        self._s = (0.0,) * _NS  # the state, as plain floats between calls
        self._nl = [0.0] * 11
        self._q = [0.0] * 14
        self._queued = [(0.0, 0.0)] * self.delay_steps
        self._hold = (0.0, 0.0)
        self._was_held = True
        self._step = 0
        self._rng = np.random.default_rng(self.settings.seed)
        self.sensors = SensorChain(self.rig, self.settings, self._rng)
        self.faults = FaultSet(self.rig, self.sample_rate)
        for spec in self.settings.faults:
            params: dict[str, Any] = {}
            if spec.duration_s is not None:
                params["duration_s"] = spec.duration_s
            if spec.fraction is not None:
                params["fraction"] = spec.fraction
            if spec.flagged is not None:
                params["flagged"] = spec.flagged
            if spec.velocity_m_s is not None:
                params["velocity_m_s"] = spec.velocity_m_s
            if spec.value is not None:
                params["value"] = spec.value
            self.faults.add(spec.kind, spec.channel, spec.at_s, 0, **params)
        self._last_values = np.full(self.n_channels, np.nan)
        self._last_time = 0.0
        self.last_status = np.zeros(0, dtype=np.int64)
        self._flat = np.zeros(0)
        self._one_sp = np.zeros((1, 2))
        self._one_val = np.zeros((1, self.n_channels))
        self._one_t = np.zeros(1)
        self._home = tuple(self.home_m.tolist())
        self._stops = tuple(self.end_stop_m.tolist())
        gain = self.sensors.gain
        if np.any(gain != 1.0):
            # a mis-wired or mis-scaled sensor: its reading rows scaled (a copy:
            # the linear model's matrices are the truth, shared)
            self._cy = self._cy * gain[:, None]
        # true value (times the sensor gains) plus the sensor offsets
        self._y0b = gain * self._y0 + self.sensors.offset

    @property
    def time_s(self) -> float:
        """Plant time of the next reading (s)."""
        return self._step * self.period_s

    @property
    def actuator_positions(self) -> np.ndarray:
        """True post positions (m), without sensor noise."""
        return np.array(self._s[_A2 : _A2 + 2]) + self.home_m

    @property
    def state(self) -> np.ndarray:
        """Copy of the state vector (see :data:`STATE_NAMES`)."""
        return np.array(self._s)

    def inject_fault(
        self, kind: str, channel: str | None = None, at_s: float | None = None, **params: Any
    ) -> Fault:
        """Inject a fault (see :mod:`drivers.sim.faults`); ``at_s=None`` starts it now."""
        return self.faults.add(kind, channel, at_s, self._step, **params)

    def clear_faults(self) -> None:
        """Remove every fault, including those from the settings."""
        self.faults.clear()

    # -- rewinding (virtual time only) ----------------------------------------------

    def snapshot(self) -> tuple:
        """Everything that stepping changes, so that :meth:`restore` can take
        the rig back to this sample exactly (state, transport delay, noise
        stream, faults): the drive loop's speculative blocks in virtual time.

        Cheap (a few microseconds): most of the state is immutable tuples,
        replaced rather than mutated by a step, so references suffice."""
        faults = self.faults.faults
        return (
            self._s,
            self._nl,
            self._q,
            self._queued,
            self._hold,
            self._was_held,
            self._step,
            self._last_values.copy(),
            self._last_time,
            self.last_status,
            self.sensors.noise.snapshot(),
            list(faults),
            [f.frozen for f in faults],
        )

    def restore(self, snap: tuple) -> None:
        """Back to the sample of ``snap`` (from :meth:`snapshot` of this rig,
        with no :meth:`reset` in between); later readings repeat bit for bit."""
        (
            self._s,
            self._nl,
            self._q,
            self._queued,
            self._hold,
            self._was_held,
            self._step,
            last_values,
            self._last_time,
            self.last_status,
            noise,
            faults,
            frozen,
        ) = snap
        self._last_values[:] = last_values
        self.sensors.noise.restore(noise)
        # keep a fault injected after the snapshot (by another thread, say)
        known = {id(f) for f in faults}
        added = [f for f in self.faults.faults if id(f) not in known]
        for f, fr in zip(faults, frozen, strict=True):
            f.frozen = fr
        self.faults.faults = [*faults, *added]

    # -- stepping -------------------------------------------------------------------

    def step(self, setpoints: np.ndarray, active: bool) -> None:
        """Advance one sample period with ``setpoints`` (m) if ``active``, else
        holding the posts where they are; the reading it passes over is kept for
        :meth:`measure`."""
        self._pending, _ = self.exchange_one(setpoints, active, self._one_val[0])

    def measure(self, out: np.ndarray) -> Status:
        """Copy the reading taken by the last :meth:`step` into ``out`` (n_channels,)."""
        out[:] = self._one_val[0]
        return self._pending

    def _update_hold(self, held: bool) -> None:
        if held and not self._was_held:
            self._hold = (self._s[_A2], self._s[_A2 + 1])
        self._was_held = held

    def run_block(
        self, setpoints: np.ndarray, active: bool, values: np.ndarray, timestamps: np.ndarray
    ) -> Status:
        """Read and advance ``n`` samples: for each, take the reading, then apply
        its setpoint for one sample period.

        Parameters
        ----------
        setpoints : numpy.ndarray, shape (n, 2)
            Post position commands (m); ignored (posts held) unless ``active``.
        active : bool
            Whether the commands are honoured.
        values : numpy.ndarray, shape (n, n_channels)
            Filled with the readings.
        timestamps : numpy.ndarray, shape (n,)
            Filled with the reading times (s); frozen during a comm loss.

        Returns
        -------
        Status
            OR of the status of every sample; per-sample bits in :attr:`last_status`.
        """
        n = setpoints.shape[0]
        k0 = self._step
        if active and not np.isfinite(setpoints).all():
            self._refuse(setpoints)
        status = np.zeros(n, dtype=np.int64)
        comm = np.zeros(n, dtype=bool)
        # segments: constant physical faults, and short enough to keep the work
        # buffer small (a long drive in one call must not allocate per sample)
        cuts = set(self.faults.breakpoints(k0, k0 + n))
        cuts.update(range(k0 + _SEGMENT, k0 + n, _SEGMENT))
        bounds = [k0, *sorted(cuts), k0 + n]
        for lo, hi in itertools.pairwise(bounds):
            fstate = self.faults.plant_state(lo)
            held = (not active) or fstate.comm_lost
            self._update_hold(held)
            cmds = None if held else (setpoints[lo - k0 : hi - k0] - self.home_m).tolist()
            hist = self._advance(
                cmds, hi - lo, fstate.stalled, fstate.capacity_fraction, runaway=fstate.runaway
            )
            np.matmul(hist, self._cy.T, out=values[lo - k0 : hi - k0])
            status[lo - k0 : hi - k0] |= int(fstate.status)
            on_stop = np.abs(hist[:, _NU + _A2 : _NU + _A2 + 2]) >= self.end_stop_m
            status[lo - k0 : hi - k0][on_stop.any(axis=1)] |= int(Status.ACTUATOR_FAULT)
            comm[lo - k0 : hi - k0] = fstate.comm_lost
        self._step = k0 + n
        values += self._y0b
        saturated = self.sensors.apply(values)
        status[saturated] |= int(Status.OUT_OF_RANGE)
        self.faults.apply_sensors(values, k0, self._last_values, status)
        timestamps[:] = np.arange(k0, k0 + n) * self.period_s
        stale = self.faults.stale_rows(k0, n)
        if stale is not None:
            comm |= stale  # the last frame again, with no bit
        if comm.any():
            for i in np.flatnonzero(comm):
                values[i] = self._last_values if i == 0 else values[i - 1]
                timestamps[i] = self._last_time if i == 0 else timestamps[i - 1]
        if n:
            self._last_values = values[-1].copy()
            self._last_time = float(timestamps[-1])
        self.last_status = status
        return Status(int(np.bitwise_or.reduce(status))) if n else Status.OK

    def _refuse(self, setpoints: np.ndarray) -> None:
        bad = np.argwhere(~np.isfinite(np.atleast_2d(setpoints)))[0]
        name = self.rig.actuators[int(bad[-1])].name
        raise DriverError(
            f"sim: non-finite setpoint {np.atleast_2d(setpoints)[tuple(bad)]} for actuator "
            f"{name!r}; nothing applied"
        )

    def exchange_one(
        self,
        setpoints: np.ndarray,
        active: bool,
        out: np.ndarray,
    ) -> tuple[Status, float]:
        """One sample of :meth:`run_block` (the same readings), with less
        overhead when no fault is armed; fills ``out`` (n_channels,) and returns
        the status and the reading's time (s). Called in the real-time loop."""
        if self.faults.faults and self.faults.prune(self._step):
            self._one_sp[0] = setpoints
            status = self.run_block(self._one_sp, active, self._one_val, self._one_t)
            out[:] = self._one_val[0]
            return status, float(self._one_t[0])
        held = not active
        if held is not self._was_held:
            self._update_hold(held)
        if held:
            cmds = None
        else:
            h2, h3 = self._home
            c2, c3 = setpoints.tolist() if isinstance(setpoints, np.ndarray) else setpoints
            if not (isfinite(c2) and isfinite(c3)):
                self._refuse(setpoints)
            cmds = [(c2 - h2, c3 - h3)]
        a2, a3 = self._q[8:10]  # the posts where this reading is taken
        self._advance(cmds, 1, (False, False), (1.0, 1.0), rows=False)
        np.dot(self._cy, self._flat[: _NU + _NS], out=out)
        out += self._y0b
        s2, s3 = self._stops
        status = _OK
        if a2 >= s2 or -a2 >= s2 or a3 >= s3 or -a3 >= s3:
            status = Status.ACTUATOR_FAULT
        if self.sensors.apply_one(out):
            status |= Status.OUT_OF_RANGE
        t = self._step * self.period_s
        self._step += 1
        self._last_values[:] = out
        self._last_time = t
        return status, t
