"""Spectrum of the cyclic PPM (docs/method.md §2–3): closed form vs FFT, proximity, safe windows."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from objectives.path import DoorPath, pick_place_cycle
from objectives.profiles import cycle_time_s
from objectives.spectrum import (
    amplitude_spectrum,
    harmonic_amplitudes,
    harmonic_proximity,
    resonant_cycle_times,
    safe_cycle_time_windows,
)

STROKE_MM = 500.0
DWELL_S = 0.02
CASE_B = (2000.0, 50000.0, 2.5e6)
PAPER_BAND_HZ = (6.76, 9.2)
ODD = np.array([1, 3, 5, 7])


def _line(length_mm):
    """A straight path of the given length: the arc law is then the stroke law of docs/method.md §2."""
    return DoorPath(((0.0, 0.0, 0.0), (0.0, length_mm, 0.0)), blend_radius_mm=0.0)


def _fft_harmonics(v, a, j, dwell_s=DWELL_S, stroke_mm=STROKE_MM, n_periods=8, n=2**15):
    """FFT amplitudes at orders 1…9 of the sampled cyclic arc acceleration (mm/s^2)."""
    cycle = pick_place_cycle(_line(stroke_mm), v, a, j, dwell_s)
    t = np.arange(n) / n * n_periods * cycle.period_s
    acc = cycle.arc_motion(t).acc_mm_s2
    spec = amplitude_spectrum(acc, n / (n_periods * cycle.period_s))
    return spec.amplitude[np.arange(1, 10) * n_periods], spec.amplitude.max()


@pytest.mark.parametrize(
    "v, a, j",
    [CASE_B, (1000.0, 20000.0, 5e5), (3000.0, 80000.0, 2.5e6), (1500.0, 30000.0, 1e6),
     (3000.0, 20000.0, 5e5)],
)
def test_closed_form_matches_fft_on_odd_harmonics(v, a, j):
    fft, largest = _fft_harmonics(v, a, j)
    closed = harmonic_amplitudes(STROKE_MM, v, a, j, DWELL_S, max_order=9).amplitude_mm_s2
    np.testing.assert_allclose(closed[ODD - 1], fft[ODD - 1], rtol=0.01, atol=1e-4 * largest)


@pytest.mark.parametrize("v, a, j", [CASE_B, (1000.0, 20000.0, 5e5)])
def test_sampled_cycle_has_only_odd_harmonics(v, a, j):
    fft, largest = _fft_harmonics(v, a, j)
    assert np.all(fft[1::2] < 1e-6 * largest)  # orders 2, 4, 6, 8
    closed = harmonic_amplitudes(STROKE_MM, v, a, j, DWELL_S, max_order=8).amplitude_mm_s2
    assert np.all(closed[1::2] == 0.0)


@settings(max_examples=20, deadline=None)
@given(
    v=st.floats(1000.0, 3000.0),
    a=st.floats(20000.0, 80000.0),
    j=st.floats(5e5, 2.5e6),
    dwell=st.floats(0.0, 0.2),
    stroke=st.floats(100.0, 800.0),
)
def test_closed_form_matches_fft_over_the_box(v, a, j, dwell, stroke):
    fft, largest = _fft_harmonics(v, a, j, dwell_s=dwell, stroke_mm=stroke)
    closed = harmonic_amplitudes(stroke, v, a, j, dwell, max_order=9).amplitude_mm_s2
    np.testing.assert_allclose(closed[ODD - 1], fft[ODD - 1], rtol=0.01, atol=1e-4 * largest)


def test_case_b_cycle_time_and_frequencies():
    spec = harmonic_amplitudes(STROKE_MM, *CASE_B, DWELL_S, max_order=7)
    period = cycle_time_s(STROKE_MM, *CASE_B, DWELL_S)
    assert period == pytest.approx(0.66, abs=0.005)
    np.testing.assert_allclose(spec.freq_hz, np.arange(1, 8) / period)
    assert spec.orders.tolist() == list(range(1, 8))


def test_broadcasts_over_candidate_arrays():
    v = np.array([1000.0, 2000.0, 3000.0])[:, None]
    a = np.array([20000.0, 50000.0])[None, :]
    spec = harmonic_amplitudes(STROKE_MM, v, a, 1e6, DWELL_S, max_order=5)
    assert spec.amplitude_mm_s2.shape == (3, 2, 5)
    assert spec.freq_hz.shape == (3, 2, 5)
    one = harmonic_amplitudes(STROKE_MM, 2000.0, 50000.0, 1e6, DWELL_S, max_order=5)
    np.testing.assert_allclose(spec.amplitude_mm_s2[1, 1], one.amplitude_mm_s2)
    np.testing.assert_allclose(spec.freq_hz[1, 1], one.freq_hz)


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(16, 4000),
    amplitude=st.floats(1e-3, 1e4),
    bin_fraction=st.floats(0.01, 0.49),
    offset=st.floats(-100.0, 100.0),
    phase=st.floats(0.0, 2 * np.pi),
)
def test_fft_amplitude_of_a_sinusoid_is_its_amplitude(n, amplitude, bin_fraction, offset, phase):
    fs_hz = 200.0
    m = max(1, int(bin_fraction * n))
    t = np.arange(n) / fs_hz
    f_hz = m * fs_hz / n
    spec = amplitude_spectrum(offset + amplitude * np.cos(2 * np.pi * f_hz * t + phase), fs_hz)
    assert spec.freq_hz[m] == pytest.approx(f_hz)
    assert spec.amplitude[m] == pytest.approx(amplitude, rel=1e-6)
    assert spec.amplitude[0] == pytest.approx(abs(offset), abs=1e-9 * (amplitude + abs(offset)))
    assert spec.freq_hz.shape == spec.amplitude.shape == (n // 2 + 1,)


def test_fft_nyquist_bin_of_even_length():
    x = np.cos(np.pi * np.arange(64))  # alternating ±1 at Nyquist
    spec = amplitude_spectrum(3.0 * x, 100.0)
    assert spec.freq_hz[-1] == pytest.approx(50.0)
    assert spec.amplitude[-1] == pytest.approx(3.0)


def test_harmonic_proximity_values_and_shape():
    lam = harmonic_proximity(1.52, 7.6, orders=[1, 3, 5, 7])
    np.testing.assert_allclose(lam, np.abs(np.array([1, 3, 5, 7]) * 1.52 - 7.6) / 7.6)
    assert lam[2] == pytest.approx(0.0, abs=1e-12)  # 5th harmonic on resonance
    grid = harmonic_proximity(np.array([[1.0, 1.3], [1.5, 2.0]]), 7.6)
    assert grid.shape == (2, 2, 4)
    assert np.all(grid >= 0)


def test_paper_safe_window_holds_0745_to_0755_s():
    windows = safe_cycle_time_windows(PAPER_BAND_HZ, max_order=7, t_range_s=(0.5, 1.2))
    assert any(lo <= 0.745 and hi >= 0.755 for lo, hi in windows)
    [(lo, hi)] = [w for w in windows if w[0] < 0.75 < w[1]]
    assert lo == pytest.approx(5 / 6.76)
    assert hi == pytest.approx(7 / 9.2)


@settings(max_examples=60, deadline=None)
@given(
    lo=st.floats(1.0, 20.0),
    width=st.floats(0.1, 10.0),
    max_order=st.integers(1, 15),
    t_min=st.floats(0.05, 1.0),
    span=st.floats(0.1, 3.0),
    u=st.floats(0.0, 1.0),
)
def test_safe_windows_keep_every_odd_harmonic_out_of_the_band(lo, width, max_order, t_min, span, u):
    band = (lo, lo + width)
    t_range = (t_min, t_min + span)
    windows = safe_cycle_time_windows(band, max_order, t_range)
    orders = np.arange(1, max_order + 1, 2)
    for w_lo, w_hi in windows:
        assert t_range[0] <= w_lo < w_hi <= t_range[1]
        period = w_lo + u * (w_hi - w_lo)
        if w_lo < period < w_hi:
            # A period one rounding inside a window's edge k/f can give k/period == f: the edges
            # are the band's own, so "in the band" is beyond rounding of them.
            freqs = orders / period
            assert not np.any((freqs > band[0] * (1 + 1e-12)) & (freqs < band[1] * (1 - 1e-12)))
    # Complement: a point of the range outside every window is resonant.
    period = t_range[0] + u * span
    if not any(w_lo <= period <= w_hi for w_lo, w_hi in windows):
        assert any(t_lo <= period <= t_hi for t_lo, t_hi in resonant_cycle_times(band, max_order))


def test_whole_range_resonant_gives_no_window():
    assert safe_cycle_time_windows(PAPER_BAND_HZ, 7, (0.6, 0.7)) == []


@pytest.mark.parametrize(
    "call",
    [
        lambda: harmonic_amplitudes(STROKE_MM, -1.0, 5e4, 1e6, 0.02),
        lambda: harmonic_amplitudes(STROKE_MM, np.nan, 5e4, 1e6, 0.02),
        lambda: harmonic_amplitudes(0.0, 2000.0, 5e4, 1e6, 0.02),
        lambda: harmonic_amplitudes(STROKE_MM, 2000.0, 5e4, 1e6, -0.1),
        lambda: harmonic_amplitudes(STROKE_MM, 2000.0, 5e4, 1e6, 0.02, max_order=0),
        lambda: amplitude_spectrum([], 200.0),
        lambda: amplitude_spectrum([1.0, np.inf], 200.0),
        lambda: amplitude_spectrum([1.0, 2.0], 0.0),
        lambda: harmonic_proximity(1.0, 0.0),
        lambda: harmonic_proximity(-1.0, 7.6),
        lambda: harmonic_proximity(1.0, 7.6, orders=[0, 1]),
        lambda: harmonic_proximity(1.0, 7.6, orders=[1.5]),
        lambda: safe_cycle_time_windows((9.2, 6.76), 7, (0.5, 1.0)),
        lambda: safe_cycle_time_windows((0.0, 9.2), 7, (0.5, 1.0)),
        lambda: safe_cycle_time_windows((6.76, np.inf), 7, (0.5, 1.0)),
        lambda: safe_cycle_time_windows(PAPER_BAND_HZ, 0, (0.5, 1.0)),
        lambda: safe_cycle_time_windows(PAPER_BAND_HZ, 7, (1.0, 0.5)),
        lambda: safe_cycle_time_windows(PAPER_BAND_HZ, 7, (-1.0, 0.5)),
        lambda: safe_cycle_time_windows(PAPER_BAND_HZ, 7, (0.5,)),
    ],
)
def test_bad_input_raises_value_error(call):
    with pytest.raises(ValueError):
        call()


def test_error_message_names_the_value():
    with pytest.raises(ValueError, match="band_hz"):
        safe_cycle_time_windows((9.2, 6.76), 7, (0.5, 1.0))
    with pytest.raises(ValueError, match="max_order"):
        harmonic_amplitudes(STROKE_MM, *CASE_B, 0.02, max_order=-2)
