"""Compiled loops of φ (:mod:`objectives.frame`), imported when φ first runs.

numba compiles them on first use and caches the machine code beside this module. Each performs
the floating-point operations of the numpy code it stands for, in the same order
(tests/objectives/test_frame.py checks them to the bit).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numba.extending import intrinsic
from numpy.typing import NDArray


@intrinsic
def fma(typingctx: Any, x: Any, y: Any, z: Any) -> Any:
    """``x·y + z`` rounded once (LLVM's ``llvm.fma``), float64: what numpy's complex product uses
    in its vector loop on a CPU with fused multiply-add."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fma(*args)

    return numba.float64(numba.float64, numba.float64, numba.float64), codegen


@numba.njit(cache=True, nogil=True)
def frame_and_sensor_rows(freq: NDArray[np.float64], freq_hz: NDArray[np.float64],
                          damping: NDArray[np.float64], gain: NDArray[np.float64], cutoff_hz: float,
                          out: NDArray[np.complex128]) -> None:
    """``out[i, k]`` = the frame's FRF (modes ``freq_hz``, Hz, ``damping``, ``gain``; docs/method.md
    §3, eq. 14) times the sensor's 2nd-order Butterworth low-pass (``cutoff_hz``; NaN: none) at
    ``freq[i, k]``, Hz: :func:`objectives.frame._modal_frf` and :func:`objectives.frame._butterworth2`
    as numpy evaluates them, including the real and imaginary parts they assemble with ``1j``;
    their complex product as numpy's vector loop forms it, ``fma(a_r, b_r, −a_i·b_i)``,
    ``fma(a_r, b_i, a_i·b_r)``, at every point (numpy's ``*`` takes that loop or a plain one
    depending on its arrays' memory layout, so its products move by one rounding from call to
    call; these do not)."""
    two_pi = 2.0 * np.pi
    for i in range(freq.shape[0]):
        for k in range(freq.shape[1]):
            w = two_pi * freq[i, k]
            w2 = w * w
            re = 0.0
            im = 0.0
            for m in range(freq_hz.size):
                wm = two_pi * freq_hz[m]
                den_re, den_im = wm * wm - w2, (2.0 * damping[m] * wm) * w
                scale = gain[m] * w2 / (den_re * den_re + den_im * den_im)
                re += scale * den_re
                im -= scale * den_im
            frf_re, frf_im = re + (0.0 * im - 0.0), 0.0 + (0.0 + im)  # re + 1j * im
            if math.isnan(cutoff_hz):
                out[i, k] = complex(frf_re, frf_im)
                continue
            wc = two_pi * cutoff_hz
            den_re, den_im = wc * wc - w * w, (math.sqrt(2.0) * wc) * w
            scale = wc * wc / (den_re * den_re + den_im * den_im)
            low = scale * den_im
            low_re, low_im = scale * den_re - (0.0 * low - 0.0), 0.0 - (0.0 + low)  # a − 1j * b
            out[i, k] = complex(fma(frf_re, low_re, -(frf_im * low_im)), fma(frf_re, low_im, frf_im * low_re))
