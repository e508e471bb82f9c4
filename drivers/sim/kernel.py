"""The simulated rig's inner loop: ``n`` samples of the exactly discretised
linear system with the nonlinear corrections held over each step (the
integration scheme is described in :mod:`drivers.sim.plant`).

The spring laws are evaluated at the deflection predicted for the middle of
the step, ``d + h/2*d'``, rather than at its start: a spring force held
over a step from its start lags the motion by half a step, which pumps
energy into a stiff spring (a negative damping ``dk*h/2`` for a local
stiffness ``dk``, as large as the tyre's damping on a bump stop); from the
mid-step prediction the held force neither adds nor removes energy (for a
mass on a held spring the step's determinant is exactly one), stable up to
``w*h = 2``. The settings' stops and tyres are checked against a quarter of
that (:mod:`drivers.sim.corrections`).

:class:`StepKernel` is a base of :class:`drivers.sim.plant.SimulatedRig`:
it reads the discretisation and the loop constants the rig sets up and
advances the rig's state (declared below).
"""

from __future__ import annotations

import math
import struct
from typing import Literal, overload

import numpy as np

from drivers.sim.corrections import stop_tension
from drivers.sim.linear import INPUT_NAMES, N_QUANTITIES, POST_STATE, STATE_NAMES

__all__ = ["StepKernel"]

_NS, _NU = len(STATE_NAMES), len(INPUT_NAMES)
_A2 = POST_STATE
_PUT_INPUTS = struct.Struct(f"{_NU}d").pack_into
_GET_QUANTITIES = struct.Struct(f"{N_QUANTITIES}d").unpack_from
_PUT_STATE = struct.Struct(f"{_NS}d").pack_into
_GET_STATE = struct.Struct(f"{_NS}d").unpack_from


class StepKernel:
    """:meth:`_advance`, the simulated rig's integration loop."""

    # The discretisation and constants (set by SimulatedRig.__init__) ...
    substeps: int
    step_s: float
    delay_steps: int
    _g: np.ndarray
    _consts: tuple
    # ... and the state it advances (SimulatedRig.reset, restore).
    _s: tuple[float, ...]
    _nl: list[float]
    _q: list[float]
    _queued: list[tuple[float, float]]
    _hold: tuple[float, float]
    _flat: np.ndarray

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
