"""Fixed-threshold detection on exponential power (method.md section 3, first row)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from radarmap import BuildContext, Detections, check_range


def fixed_threshold(pfa: float, mean_power: float) -> float:
    """Threshold ``tau`` with ``P(x > tau) = pfa`` for exponential power of mean ``mu``: ``-mu ln(pfa)``.

    Parameters
    ----------
    pfa : float
        Design probability of false alarm, in (0, 1).
    mean_power : float
        Mean noise power ``mu``, in whitened power, > 0.

    Returns
    -------
    float
        The threshold ``tau``, in whitened power.
    """
    return -mean_power * math.log(pfa)


def fixed_pd(snr: np.ndarray, pfa: float) -> np.ndarray:
    """Swerling I probability of detection of a fixed threshold: ``pfa ** (1 / (1 + S))``.

    Parameters
    ----------
    snr : ndarray, any shape
        Mean signal-to-noise ratio ``S``, linear (not dB), >= 0.
    pfa : float
        Design false-alarm probability, in (0, 1).

    Returns
    -------
    ndarray, shape of ``snr``
        Probability of detection, in [pfa, 1).
    """
    return np.power(pfa, 1.0 / (1.0 + np.asarray(snr, dtype=float)))


#: The median is taken over every MEDIAN_STRIDE-th bin of a scan (a sample large enough that
#: its error is negligible, at a seventh of the cost).
MEDIAN_STRIDE = 7


def median_noise_power(power: np.ndarray, stride: int = MEDIAN_STRIDE) -> tuple[float, int]:
    """Estimate the mean of exponential noise from the median of a scan: ``median / ln 2``.

    The median ignores the few bins that hold targets. Its relative variance is
    ``1 / (n ln(2)^2)`` for ``n`` noise samples.

    Parameters
    ----------
    power : ndarray, any shape
        Whitened power of a scan, linear (not dB).
    stride : int
        Every ``stride``-th value (of the flattened scan) is used.

    Returns
    -------
    mean_power : float
        Estimated mean noise power, in the units of ``power``.
    n : int
        The number of values the median was taken over.
    """
    sample = power.ravel()[::stride]
    if not np.all(sample > 0):
        # clipped zeros are no noise sample: with more than half of them the median would be 0
        # and every non-zero bin a detection
        sample = sample[sample > 0]
        if not sample.size:
            return 0.0, 0
    return float(np.median(sample)) / math.log(2.0), sample.size


class FixedThresholdDetector:
    """Declare a target where power exceeds ``-mu ln(pfa)``.

    The noise mean ``mu`` is the known ``noise_power`` or, when that is not given, estimated
    once per scan from the median power of the scan (every seventh bin of it).
    """

    name: ClassVar[str] = "fixed"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        pfa : float
            Design probability of false alarm per bin, in (0, 1).
        noise_power : float or None
            Known mean noise power in the whitened domain; None estimates it per scan.
        """

        pfa: float = 1.0e-6
        noise_power: float | None = None

        def __post_init__(self) -> None:
            check_range("pfa", self.pfa, low=0.0, high=1.0, low_open=True, high_open=True)
            if self.noise_power is not None:
                check_range("noise_power", self.noise_power, low=0.0, low_open=True)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params
        self.pfa = params.pfa
        self._n_estimate = None

    def detect(self, power: np.ndarray) -> Detections:
        """Apply the threshold to whitened power.

        Parameters
        ----------
        power : ndarray, shape (n_azimuths, n_bins)
            Whitened power (exponential in noise), linear (not dB).

        Returns
        -------
        Detections
            ``mask`` of shape (n_azimuths, n_bins); ``threshold`` and ``noise_estimate``
            broadcast to that shape, in whitened power; ``n_reference`` (0) and ``tested``
            (True) of shape (1,): every bin is tested alike; ``pfa`` the design value.
        """
        mu = self.params.noise_power
        if mu is None:
            mu, self._n_estimate = median_noise_power(power)
            mu = max(mu, np.finfo(float).tiny)
        tau = fixed_threshold(self.pfa, mu)
        return Detections(
            mask=power > tau,
            threshold=np.broadcast_to(tau, power.shape),
            noise_estimate=np.broadcast_to(mu, power.shape),
            n_reference=np.zeros(1, dtype=np.int64),
            tested=np.ones(1, dtype=bool),
            pfa=self.pfa,
        )

    def pd(self, snr: np.ndarray, detections: Detections | None = None) -> np.ndarray:
        """Swerling I probability of detection at mean SNR ``snr``, the same at every bin.

        Parameters
        ----------
        snr : ndarray, any shape
            Mean signal-to-noise ratio, linear (not dB), >= 0.
        detections : Detections or None
            Unused: every bin has the same curve.

        Returns
        -------
        ndarray, shape of ``snr``
            Probability of detection, in [pfa, 1).
        """
        return fixed_pd(snr, self.pfa)

    def pd_slope(self, snr: np.ndarray, detections: Detections | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``pd`` and its derivative in ``snr``: ``Pd ln(1/Pfa) / (1 + S)^2``.

        Parameters
        ----------
        snr : ndarray, any shape
            Mean signal-to-noise ratio, linear (not dB), >= 0.
        detections : Detections or None
            Unused: every bin has the same curve.

        Returns
        -------
        pd : ndarray, shape of ``snr``
            Probability of detection, in [pfa, 1).
        slope : ndarray, shape of ``snr``
            ``dPd / dS`` per unit of linear SNR, >= 0.
        """
        one_plus = 1.0 + np.asarray(snr, dtype=float)
        pd = np.power(self.pfa, 1.0 / one_plus)
        return pd, pd * -math.log(self.pfa) / one_plus**2

    def noise_relative_variance(self, detections: Detections | None = None) -> float:
        """``Var(mu_hat) / mu^2``: 0 for a known noise power, ``1 / (n ln(2)^2)`` for the median.

        Parameters
        ----------
        detections : Detections or None
            Unused: the estimate is one per scan, that of the last scan detected on.

        Returns
        -------
        float
            Relative variance of the noise estimate, dimensionless, >= 0 (0 before any scan).
        """
        if self.params.noise_power is not None or not self._n_estimate:
            return 0.0
        return 1.0 / (self._n_estimate * math.log(2.0) ** 2)
