"""An MPU9250-like accelerometer axis, as the simulated cells read their accelerations.

One axis of the chip (docs/method.md §4), on its internal clock (``internal_fs_hz``, 1 kHz on the
chip): bias and white noise (datasheet density) are added, the ADC clips at the range (before
the filter, as the chip does: clipping makes the spurious harmonics the paper saw), the digital
low-pass (a 2nd-order Butterworth at the datasheet's −3 dB bandwidth; its 5 ms group delay
matches the datasheet's 4.9 ms) smooths it, the host reads it at its own output times, and
the register holds 16 bits (``range/32768`` per LSB).

Used by :mod:`adapters.simulated` and :mod:`adapters.mujoco_cell`, so both cells' sensors are
the same model.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy import signal as sps

# Physics: standard gravity, m/s² (converts g and mg of the datasheet).
STANDARD_GRAVITY = 9.80665
# Physics: a signed 16-bit output register spans ±32768 LSB over ± range.
ADC_HALF_SCALE_LSB = 32768


class ImuOptions(BaseModel):
    """One MPU9250-like accelerometer axis (Y). Defaults from the MPU-9250 datasheet.

    Attributes
    ----------
    range_g : {2, 4, 8, 16}
        Full scale, g. Ours: 16 (the platform reaches ≈ 16 g on the blends at 3 m/s).
    dlpf_hz : float
        −3 dB bandwidth of the digital low-pass, Hz, < ``internal_fs_hz/2``. Datasheet
        choices: 5.05, 10.2, 21.2, 44.8, 99, 218.1, 420; default 44.8 (A_DLPFCFG = 3, the
        usual choice at 200 Hz output).
    noise_ug_rthz : float
        White-noise density, µg/√Hz, >= 0 (datasheet: 300).
    bias_mg : float
        Largest initial zero-g offset, mg, >= 0 (datasheet X/Y: ±60); the rig draws each
        sensor's bias uniformly in ±bias_mg once.
    bias_drift_mg : float
        Standard deviation of the repeat-to-repeat bias change, mg, >= 0. Ours: 1 (datasheet
        ±1.5 mg/K, a fraction of a kelvin between repeats).
    """

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)
    range_g: Literal[2, 4, 8, 16] = 16
    dlpf_hz: float = Field(44.8, gt=0)
    noise_ug_rthz: float = Field(300.0, ge=0)
    bias_mg: float = Field(60.0, ge=0)
    bias_drift_mg: float = Field(1.0, ge=0)

    @property
    def range_m_s2(self) -> float:
        """Full scale, m/s²."""
        return self.range_g * STANDARD_GRAVITY

    @property
    def lsb_m_s2(self) -> float:
        """Quantisation step, ``range/32768``, m/s²."""
        return self.range_m_s2 / ADC_HALF_SCALE_LSB

    def dlpf(self, internal_fs_hz: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(b, a)`` of the digital low-pass at the internal rate (Hz)."""
        return sps.butter(2, self.dlpf_hz, fs=internal_fs_hz)


def read_axis(
    true_acc_m_s2: NDArray, t_fine_s: NDArray, t_read_s: NDArray, imu: ImuOptions,
    internal_fs_hz: float, dlpf: tuple[NDArray, NDArray], bias_m_s2: float, rng: np.random.Generator,
) -> tuple[NDArray[np.float64], bool]:
    """One axis read through the chip: bias + noise, ADC clip, DLPF, read, 16-bit quantisation.

    Parameters
    ----------
    true_acc_m_s2 : ndarray of shape (n,)
        The acceleration the axis feels, m/s², on the internal clock ``t_fine_s``.
    t_fine_s : ndarray of shape (n,)
        Internal clock, s, step ``1/internal_fs_hz``.
    t_read_s : ndarray of shape (m,)
        Times the host reads the register (its clock), s, inside ``t_fine_s``.
    imu : ImuOptions
    internal_fs_hz : float
        Internal rate, Hz (sets the noise per sample).
    dlpf : (b, a)
        :meth:`ImuOptions.dlpf` at ``internal_fs_hz``.
    bias_m_s2 : float
        Zero-g offset of this repeat, m/s².
    rng : numpy.random.Generator
        Draws the noise.

    Returns
    -------
    acc_m_s2 : ndarray of shape (m,)
        The register values, m/s² (multiples of ``imu.lsb_m_s2``).
    clipped : bool
        The ADC clipped at least one internal sample.
    """
    sigma = imu.noise_ug_rthz * 1e-6 * STANDARD_GRAVITY * math.sqrt(internal_fs_hz / 2.0)
    x = true_acc_m_s2 + bias_m_s2 + sigma * rng.standard_normal(true_acc_m_s2.size)
    full = imu.range_m_s2
    clipped = bool(np.any(np.abs(x) > full))
    x = np.clip(x, -full, full)
    b, a = dlpf
    x, _ = sps.lfilter(b, a, x, zi=sps.lfilter_zi(b, a) * x[0])
    read = np.interp(t_read_s, t_fine_s, x)
    lsb = imu.lsb_m_s2
    counts = np.clip(np.round(read / lsb), -ADC_HALF_SCALE_LSB, ADC_HALF_SCALE_LSB - 1)
    return counts * lsb, clipped
