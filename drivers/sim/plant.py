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

The spring laws are evaluated at the deflection predicted for the middle of
the step, ``d + h/2*d'``, rather than at its start: a spring force held
over a step from its start lags the motion by half a step, which pumps
energy into a stiff spring (a negative damping ``dk*h/2`` for a local
stiffness ``dk``, as large as the tyre's damping on a bump stop); from the
mid-step prediction the held force neither adds nor removes energy (for a
mass on a held spring the step's determinant is exactly one), stable up to
``w*h = 2``. The settings' stops and tyres are checked against a quarter of
that (:mod:`drivers.sim.corrections`).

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
import struct
from collections.abc import Mapping
from math import isfinite
from typing import Any, Literal, overload

import numpy as np

from drivers.base import Status
from drivers.sim.actuator import loop_gain_for_bandwidth
from drivers.sim.corrections import check_corrections, loop_constants, stop_tension
from drivers.sim.faults import Fault, FaultSet
from drivers.sim.linear import INPUT_NAMES, N_QUANTITIES, POST_STATE, STATE_NAMES, linear_rig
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
_PUT_INPUTS = struct.Struct(f"{_NU}d").pack_into
_GET_QUANTITIES = struct.Struct(f"{N_QUANTITIES}d").unpack_from
_PUT_STATE = struct.Struct(f"{_NS}d").pack_into
_GET_STATE = struct.Struct(f"{_NS}d").unpack_from


class SimulatedRig:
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

    @overload
    def _advance(
        self,
        cmds: list | None,
        n: int,
        stalled: tuple[bool, ...],
        capacity: tuple[float, ...],
        rows: Literal[True] = ...,
        *,
        runaway: tuple[float, ...] = ...,
    ) -> np.ndarray: ...
    @overload
    def _advance(
        self,
        cmds: list | None,
        n: int,
        stalled: tuple[bool, ...],
        capacity: tuple[float, ...],
        rows: Literal[False],
        *,
        runaway: tuple[float, ...] = ...,
    ) -> None: ...
    def _advance(
        self,
        cmds: list | None,
        n: int,
        stalled: tuple[bool, ...],
        capacity: tuple[float, ...],
        rows: bool = True,
        *,
        runaway: tuple[float, ...] = (0.0, 0.0),
    ) -> np.ndarray | None:
        """The inner loop: ``n`` samples of ``substeps`` steps each (the
        constants in the order :func:`drivers.sim.corrections.loop_constants` gives them).

        Steps run in one flat buffer of rows ``[u_j, s_j]``: the product for
        step ``j`` writes ``s_(j+1)`` straight into row ``j+1`` and the
        quantities ``q_(j+1)`` just after it (where row ``j+2`` will be
        written later), so recording costs nothing and no product overlaps its
        input. Returns the rows at the start of each sample, shape (n, 25)
        (a view of the buffer, valid until the next call), unless ``rows`` is false.
        A post with a non-zero ``runaway`` velocity (m/s) moves at it whatever
        its command (a valve stuck open), up to its end stop.
        """
        (
            nonlinear,
            law,
            stops,
            hh,
            ih,
            kl1,
            kl2,
            kl3,
            k1,
            k2,
            k3,
            iha,
            negn,
            xt,
            ta1,
            ta2,
            ta3,
            tb1,
            tb2,
            tb3,
            stop,
            cr1,
            cr2,
            cr3,
            cc1,
            cc2,
            cc3,
            fric,
            ivf,
            f02,
            f03,
            kt2,
            kt3,
            ct2,
            ct3,
            cap0,
            iu2,
            iu3,
            id2,
            id3,
            mp2,
            mp3,
            mg2,
            mg3,
            vmax2,
            vmax3,
            amax2,
            amax3,
        ) = self._consts
        nsub = self.substeps
        m = n * nsub
        row = _NU + _NS
        size = row * (m + 2) + N_QUANTITIES
        if self._flat.shape[0] < size:
            self._flat = np.zeros(max(size, 2 * self._flat.shape[0]))
        flat = self._flat
        buf = flat.data
        _PUT_STATE(buf, _NU * 8, *self._s)
        gdot = self._g.dot
        sqrt, tanh = math.sqrt, math.tanh
        cap2, cap3 = cap0 * capacity[0], cap0 * capacity[1]
        h = self.step_s
        lim2, lim3 = vmax2 * h, vmax3 * h
        st2, st3 = stalled
        u2, u3 = runaway  # run-away velocities (m/s)
        rv2, rv3 = u2 * h, u3 * h  # and travel per step (m)
        # a post whose motion a fault dictates: one flag, so a healthy step tests one bool
        fx2, fx3 = st2 or u2 != 0.0, st3 or u3 != 0.0
        a2s, a3s = self._s[_A2 : _A2 + 2]
        lo, hi = stop[0], stop[1]
        n1, n2, n3, t2, t3, dv2, dv3, pa2, pa3, vt2, vt3 = self._nl
        d1, d2, d3, e1, e2, e3, f2, f3, a2, a3, q2, q3, g2, g3 = self._q
        # the transport delay: commands reach the valves delay_steps steps late
        if cmds is None:
            steps = [self._hold] * m
        elif nsub == 1:
            steps = cmds
        else:
            steps = [c for c in cmds for _ in range(nsub)]
        if self.delay_steps:
            queued = self._queued + steps
            steps, self._queued = queued[:m], queued[m:]
        # struct moves the floats in and out of the buffer faster than numpy
        # slicing does for a handful of values
        put_inputs, get_quantities = _PUT_INPUTS, _GET_QUANTITIES
        o = 0
        for r2, r3 in steps:
            put_inputs(buf, o * 8, r2, r3, n1, n2, n3, t2, t3, dv2, dv3, pa2, pa3)
            a2p, a3p = a2, a3
            gdot(flat[o : o + row], out=flat[o + row + _NU : o + 2 * row + N_QUANTITIES])
            o += row
            (d1, d2, d3, e1, e2, e3, f2, f3, a2, a3, q2, q3, g2, g3) = get_quantities(
                buf, (o + row) * 8
            )
            # hard limits of the posts: speed over the step, end stops, stall
            # (the tyre force follows the corrected position)
            if fx2 or not (-lim2 < a2 - a2p < lim2 and -amax2 < a2 < amax2):
                if st2:
                    x = a2s
                elif fx2:
                    x = min(max(a2p + rv2, -amax2), amax2)
                else:
                    x = min(max(a2, a2p - lim2, -amax2), a2p + lim2, amax2)
                f2 += kt2 * (x - a2)
                a2 = flat[o + _NU + _A2] = x
            if fx3 or not (-lim3 < a3 - a3p < lim3 and -amax3 < a3 < amax3):
                if st3:
                    x = a3s
                elif fx3:
                    x = min(max(a3p + rv3, -amax3), amax3)
                else:
                    x = min(max(a3, a3p - lim3, -amax3), a3p + lim3, amax3)
                f3 += kt3 * (x - a3)
                a3 = flat[o + _NU + _A2 + 1] = x
            if nonlinear:
                # the springs at the deflection predicted for mid-step (see the module notes)
                m1, m2, m3 = d1 + hh * e1, d2 + hh * e2, d3 + hh * e3
                if law == 1:  # cubic
                    n1, n2, n3 = kl1 * m1 * m1 * m1, kl2 * m2 * m2 * m2, kl3 * m3 * m3 * m3
                elif law == 2:  # air: P0*(1 - (1 + d/h)^-n) - k*d, tangent when deep
                    x = 1.0 + m1 * iha
                    n1 = kl1 * (1.0 - x**negn) - k1 * m1 if x >= xt else ta1 + tb1 * m1
                    x = 1.0 + m2 * iha
                    n2 = kl2 * (1.0 - x**negn) - k2 * m2 if x >= xt else ta2 + tb2 * m2
                    x = 1.0 + m3 * iha
                    n3 = kl3 * (1.0 - x**negn) - k3 * m3 if x >= xt else ta3 + tb3 * m3
                else:
                    n1 = n2 = n3 = 0.0
                if stops:
                    if not lo < m1 < hi:
                        n1 += stop_tension(m1, stop)
                    if not lo < m2 < hi:
                        n2 += stop_tension(m2, stop)
                    if not lo < m3 < hi:
                        n3 += stop_tension(m3, stop)
                n1 += (cr1 if e1 > 0.0 else cc1) * e1
                n2 += (cr2 if e2 > 0.0 else cc2) * e2
                n3 += (cr3 if e3 > 0.0 else cc3) * e3
                if fric:
                    n1 += fric * tanh(e1 * ivf)
                    n2 += fric * tanh(e2 * ivf)
                    n3 += fric * tanh(e3 * ivf)
                # the load on each piston: the wheel force (zero when airborne) and
                # the platen's weight and inertia
                ft2, ft3 = f02 + f2, f03 + f3
                ft2 = (ft2 if ft2 > 0.0 else 0.0) + mg2 + mp2 * g2
                ft3 = (ft3 if ft3 > 0.0 else 0.0) + mg3 + mp3 * g3
                # load-flow relation of the valve (actuator.load_flow_factor)
                if q2 > 0.0:
                    x = cap2 - ft2
                    v2 = q2 * sqrt(x * iu2) if x > 0.0 else 0.0
                else:
                    x = cap2 + ft2
                    v2 = q2 * sqrt(x * id2) if x > 0.0 else 0.0
                if q3 > 0.0:
                    x = cap3 - ft3
                    v3 = q3 * sqrt(x * iu3) if x > 0.0 else 0.0
                else:
                    x = cap3 + ft3
                    v3 = q3 * sqrt(x * id3) if x > 0.0 else 0.0
            else:
                v2, v3 = q2, q3
            if not -vmax2 < v2 < vmax2:
                v2 = vmax2 if v2 > 0.0 else -vmax2
            if not -vmax3 < v3 < vmax3:
                v3 = vmax3 if v3 > 0.0 else -vmax3
            # on an end stop the post can only move away from it
            if not -amax2 < a2 < amax2 and (a2 > 0.0) == (v2 > 0.0):
                v2 = 0.0
            if not -amax3 < a3 < amax3 and (a3 > 0.0) == (v3 > 0.0):
                v3 = 0.0
            if fx2:  # stalled, on its end stop, or running away at u2
                v2 = 0.0 if st2 or not -amax2 < a2 < amax2 else u2
            if fx3:
                v3 = 0.0 if st3 or not -amax3 < a3 < amax3 else u3
            # the posts' mean acceleration over the step just ended (for the sensors)
            pa2, pa3 = (v2 - vt2) * ih, (v3 - vt3) * ih
            vt2, vt3 = v2, v3
            v2 -= q2
            v3 -= q3
            if nonlinear:
                # lift-off: the tyre cannot pull. Judged with the velocity the post
                # will really have over this step, so the reading is never negative.
                ft2 = f02 + f2 + ct2 * (v2 - dv2)
                t2 = -ft2 if ft2 < 0.0 else 0.0
                ft3 = f03 + f3 + ct3 * (v3 - dv3)
                t3 = -ft3 if ft3 < 0.0 else 0.0
            dv2, dv3 = v2, v3
        self._s = _GET_STATE(buf, (o + _NU) * 8)
        self._nl = [n1, n2, n3, t2, t3, dv2, dv3, pa2, pa3, vt2, vt3]
        self._q = [d1, d2, d3, e1, e2, e3, f2, f3, a2, a3, q2, q3, g2, g3]
        if not rows:
            return None
        hist = flat[: row * m].reshape(m, row)
        return hist if nsub == 1 else hist[::nsub]
