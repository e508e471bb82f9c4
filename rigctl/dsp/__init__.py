"""Signal processing for the rig: the maths between time histories.

The modules here are pure numerics (arrays in, arrays out) and import only
numpy and scipy, so importing this package is cheap; import the module you
need:

- :mod:`rigctl.dsp.filtering`: apply a MIMO frequency response to long records
  without circular wrap-around (padded FFT with tapered extension, or
  overlap-add of a windowed FIR); the fix for the end error of the paper's
  figures 12-13.
- :mod:`rigctl.dsp.impulse`: the effective impulse span of a frequency
  response, and a response evaluated on any frequency grid.
- :mod:`rigctl.dsp.frf`: frequency-response estimation (H1, H2, Hv) with
  coherence, the system identification of drive-file iteration.
- :mod:`rigctl.dsp.lines`: MIMO responses line by line (series connection,
  applied to spectra).
- :mod:`rigctl.dsp.inverse`: regularised inversion of a MIMO frequency response.
- :mod:`rigctl.dsp.excitation`: identification signals (band-limited random,
  periodic random).
- :mod:`rigctl.dsp.metrics`: acceptance metrics (RMS and peak errors).

Frequency responses always have the shape ``(n_outputs, n_inputs,
n_frequencies)`` and frequencies are in Hz.
"""

__all__: list[str] = []
