"""Tabulated Swerling I detection curves (method.md 9).

A CFAR bin's curve depends on the bin only through its window (the reference cells on each
side and, for OS, the rank): ``Pd(S) = F(T / (1 + S))`` with ``F`` the false-alarm curve of that
window and ``T`` its threshold factor. In ``u = log(1 + S)`` the curve is smooth and flat at
both ends, so a cubic Hermite interpolant on evenly spaced knots, with the exact slope at every
knot, is accurate to about 1e-11 with knots 1/128 apart (measured for CA, OS, GO and SO at
N = 40, Pfa 1e-6; the test holds it to 1e-9 over S in [0, 1e6] at every window of a scan). The
slope ``dPd/du`` is interpolated the same way, from the second derivative at the knots.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

#: Knot spacing in u = log(1 + S).
U_STEP = 1.0 / 128.0
#: The last knot: S = e^40 - 1 ~ 2e17; beyond it the curve is 1 to machine precision.
U_MAX = 40.0
#: Step (in u) of the central differences at the knots (the curve is evaluated at S slightly
#: below 0 for the knot at 0: the formula holds there too).
_DIFFERENCE_STEP = 1e-3


@dataclass(frozen=True)
class PdTable:
    """Swerling I detection curves of the distinct windows of a scan, on knots in ``u = log(1 + S)``.

    Attributes
    ----------
    window_of_bin : ndarray of int64, shape (n_bins,)
        Row of the tables that holds each bin's curve.
    pd : ndarray of float64, shape (n_windows, n_knots)
        ``Pd`` at ``u = j * u_step`` (0 for a window that is not tested).
    pd_du : ndarray of float64, shape (n_windows, n_knots)
        ``dPd/du`` at the knots.
    pd_du2 : ndarray of float64, shape (n_windows, n_knots)
        ``d2Pd/du2`` at the knots.
    u_step : float
    """

    window_of_bin: np.ndarray
    pd: np.ndarray
    pd_du: np.ndarray
    pd_du2: np.ndarray
    u_step: float


def tabulate(curve: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]], window_of_bin: np.ndarray,
             n_windows: int, *, exact_slope: bool = True, u_step: float = U_STEP, u_max: float = U_MAX) -> PdTable:
    """Tabulate every window's curve.

    Parameters
    ----------
    curve : callable
        ``curve(snr, window)`` -> ``(pd, dpd_dsnr)`` for an array of linear SNRs (> -1) and a
        window's row number: the detector's own formula.
    window_of_bin : ndarray of int, shape (n_bins,)
    n_windows : int
    exact_slope : bool
        Whether ``curve``'s slope is a closed form; if not, the slopes at the knots are taken
        by fourth-order central differences of its ``pd`` (accurate to ~1e-12 here, where a
        detector's own plain central difference is ~1e-8 off).
    u_step, u_max : float
        Knot spacing and last knot in ``u = log(1 + S)``.

    Returns
    -------
    PdTable
    """
    u = np.arange(0.0, u_max + 0.5 * u_step, u_step)
    e = _DIFFERENCE_STEP

    def pd_in_u(values: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
        one_plus = np.exp(values)
        pd, slope = curve(one_plus - 1.0, window)
        return pd, slope * one_plus                     # dPd/du = dPd/dS (1 + S)

    pd = np.empty((n_windows, u.size))
    pd_du, pd_du2 = np.empty_like(pd), np.empty_like(pd)
    for w in range(n_windows):
        pd[w], pd_du[w] = pd_in_u(u, w)
        if exact_slope:
            up, down = pd_in_u(u + e, w)[1], pd_in_u(u - e, w)[1]
            pd_du2[w] = (up - down) / (2.0 * e)
        else:
            f = {m: pd_in_u(u + m * e, w)[0] for m in (-2, -1, 1, 2)}
            pd_du[w] = (f[-2] - 8.0 * f[-1] + 8.0 * f[1] - f[2]) / (12.0 * e)
            pd_du2[w] = (-f[-2] + 16.0 * f[-1] - 30.0 * pd[w] + 16.0 * f[1] - f[2]) / (12.0 * e * e)
    return PdTable(np.ascontiguousarray(window_of_bin, dtype=np.int64), pd, pd_du, pd_du2, float(u_step))


@numba.njit(cache=True, nogil=True, inline="always")
def hermite(table_value, table_slope, window, u, inverse_step, step):
    """Cubic Hermite interpolation of one tabulated curve at ``u`` (clamped to the last knot)."""
    last = table_value.shape[1] - 1
    x = u * inverse_step
    if x >= last:
        return table_value[window, last]
    j = int(x)
    t = x - j
    s = 1.0 - t
    h00 = (1.0 + 2.0 * t) * s * s
    h10 = t * s * s
    h01 = t * t * (3.0 - 2.0 * t)
    h11 = t * t * (t - 1.0)
    return (h00 * table_value[window, j] + h10 * step * table_slope[window, j]
            + h01 * table_value[window, j + 1] + h11 * step * table_slope[window, j + 1])


@numba.njit(cache=True, nogil=True, parallel=True)
def _interpolate(snr, window_of_bin, pd, pd_du, pd_du2, step, pd_out, pd_du_out):
    inverse = 1.0 / step
    for a in numba.prange(snr.shape[0]):
        for k in range(snr.shape[1]):
            u = np.log1p(snr[a, k])
            w = window_of_bin[k]
            pd_out[a, k] = hermite(pd, pd_du, w, u, inverse, step)
            pd_du_out[a, k] = hermite(pd_du, pd_du2, w, u, inverse, step)


def interpolate(table: PdTable, snr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Pd`` and ``dPd/dS`` of every bin at its SNR, from the tables.

    Parameters
    ----------
    table : PdTable
    snr : ndarray, shape (n_azimuths, n_bins)
        Mean SNR, linear (not dB), >= 0.

    Returns
    -------
    pd, slope : ndarray of float64, shape (n_azimuths, n_bins)
        Probability of detection and its derivative per unit of linear SNR.
    """
    snr = np.ascontiguousarray(snr, dtype=np.float64)
    pd, pd_du = np.empty_like(snr), np.empty_like(snr)
    _interpolate(snr, table.window_of_bin, table.pd, table.pd_du, table.pd_du2, table.u_step, pd, pd_du)
    return pd, pd_du / (1.0 + snr)
