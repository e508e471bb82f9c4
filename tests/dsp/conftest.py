"""Known linear systems for the DSP tests: digital second-order sections whose
frequency responses are known exactly (scipy.signal.freqz), so estimates can be
compared with analytic values."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal as ss


class ModalSystem:
    """A MIMO system ``H_oi(z) = sum_m phi_om psi_im R_m(z)`` of digital
    resonators ``R_m`` (bilinear transform of ``w_m^2 / (s^2 + 2 z_m w_m s + w_m^2)``).

    ``simulate`` runs it from rest with ``lfilter``; ``frf`` is its exact
    frequency response (n_outputs, n_inputs, n_f).
    """

    def __init__(self, fs_hz, modes, out_shapes, in_shapes):
        self.fs = float(fs_hz)
        self.sections = []
        for f0, zeta in modes:
            w = 2 * np.pi * f0
            self.sections.append(ss.bilinear([w * w], [1.0, 2 * zeta * w, w * w], self.fs))
        self.phi = np.asarray(out_shapes, dtype=float)  # (n_out, n_modes)
        self.psi = np.asarray(in_shapes, dtype=float)  # (n_in, n_modes)

    @property
    def n_inputs(self):
        return self.psi.shape[0]

    @property
    def n_outputs(self):
        return self.phi.shape[0]

    def simulate(self, x):
        x = np.asarray(x, dtype=float).reshape(len(x), -1)
        y = np.zeros((x.shape[0], self.n_outputs))
        for m, (b, a) in enumerate(self.sections):
            q = ss.lfilter(b, a, x @ self.psi[:, m])  # modal coordinate
            y += q[:, None] * self.phi[None, :, m]
        return y

    def frf(self, freq_hz):
        H = np.zeros((self.n_outputs, self.n_inputs, len(freq_hz)), dtype=complex)
        for m, (b, a) in enumerate(self.sections):
            _, r = ss.freqz(b, a, worN=np.asarray(freq_hz), fs=self.fs)
            H += np.outer(self.phi[:, m], self.psi[:, m])[:, :, None] * r[None, None, :]
        return H


@pytest.fixture
def two_by_two():
    """2x2 system, well separated modes (2 Hz and 7 Hz), fs = 64 Hz."""
    return ModalSystem(64.0, [(2.0, 0.08), (7.0, 0.1)], [[1.0, 0.6], [0.5, -1.0]],
                       [[1.0, 0.4], [0.3, -1.0]])  # fmt: skip


@pytest.fixture
def vehicle_like():
    """2x2 system with two close modes (bounce 1.5 Hz, pitch 1.8 Hz) plus an
    axle hop mode at 9 Hz, like the trailer on the rig; fs = 64 Hz."""
    return ModalSystem(
        64.0,
        [(1.5, 0.06), (1.8, 0.08), (9.0, 0.2)],
        [[1.0, 0.8, 0.2], [0.9, -1.0, 0.2]],
        [[0.6, 0.5, 1.0], [0.5, -0.6, 0.8]],
    )


class SaturatingPlant:
    """Drive -> response: a 2x2 modal system then ``s tanh(y / s)`` per response
    (a softening specimen: less gain at the test level than identified at a
    low level), plus Gaussian measurement noise."""

    def __init__(self, system, saturation, noise_std, seed):
        self.system = system
        self.saturation = np.asarray(saturation, dtype=float)
        self.noise_std = float(noise_std)
        self.rng = np.random.default_rng(seed)

    def __call__(self, drive):
        y = self.system.simulate(drive)
        r = self.saturation * np.tanh(y / self.saturation)
        return r + self.noise_std * self.rng.standard_normal(r.shape)


@pytest.fixture
def modal_system_class():
    return ModalSystem


@pytest.fixture
def saturating_plant_class():
    return SaturatingPlant
