"""The classical constant inverse sensor model (OctoMap's p_hit and p_miss), as likelihoods."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from radarmap import BuildContext, Detections, Likelihoods, check_range


def inverse_model_likelihoods(p_hit: float, p_miss: float) -> tuple[float, float]:
    """The ``(theta_d, theta_fa)`` whose Bayes update is the inverse model's.

    The inverse model adds ``logit(p_hit)`` to a cell's log-odds on a detection and
    ``logit(p_miss)`` otherwise. With ``r1 = p_hit / (1 - p_hit)`` and ``r0 = p_miss / (1 - p_miss)``
    the likelihoods solving ``theta_d / theta_fa = r1`` and ``(1 - theta_d) / (1 - theta_fa) = r0``
    are ``theta_fa = (1 - r0) / (r1 - r0)`` and ``theta_d = r1 theta_fa`` (0.4667 and 0.2 for
    OctoMap's 0.7 and 0.4).

    Parameters
    ----------
    p_hit : float
        Occupancy probability after one detection from the 0.5 prior, in (0.5, 1).
    p_miss : float
        Occupancy probability after one miss from the 0.5 prior, in (0, 0.5).

    Returns
    -------
    theta_d, theta_fa : float
        Probabilities of detection given occupied and given empty, ``0 < theta_fa < theta_d < 1``.
    """
    r1, r0 = p_hit / (1.0 - p_hit), p_miss / (1.0 - p_miss)
    theta_fa = (1.0 - r0) / (r1 - r0)
    return r1 * theta_fa, theta_fa


class ConstantLikelihood:
    """Every cell's decision trusted alike, whatever its signal: the paper's classical baseline.

    The likelihoods are per cell (not per bin), as an inverse sensor model's are.
    """

    name: ClassVar[str] = "constant"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        p_hit, p_miss : float
            Occupancy probability after one detection / one miss from the 0.5 prior
            (OctoMap's 0.7 and 0.4); ``p_miss < 0.5 < p_hit``.
        """

        p_hit: float = 0.7
        p_miss: float = 0.4

        def __post_init__(self) -> None:
            check_range("p_hit", self.p_hit, low=0.5, high=1.0, low_open=True, high_open=True)
            check_range("p_miss", self.p_miss, low=0.0, high=0.5, low_open=True, high_open=True)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params
        # p_miss < 0.5 < p_hit makes r0 < 1 < r1, so 0 < theta_fa < theta_d < 1
        self.theta_d, self.theta_fa = inverse_model_likelihoods(params.p_hit, params.p_miss)

    def estimate(self, power: np.ndarray, detections: Detections, detector: object) -> Likelihoods:
        """The same likelihoods for every cell, whatever the signal.

        Parameters
        ----------
        power : ndarray, shape (n_azimuths, n_bins)
            Whitened power (unused).
        detections : Detections
            The detector's output on the scan: its ``tested``.
        detector : Detector
            Unused.

        Returns
        -------
        Likelihoods
            Scalar ``theta_d`` and ``theta_fa`` (standard deviations 0), per cell
            (``per_cell=True``); ``informative`` the detections' ``tested``.
        """
        return Likelihoods(np.float64(self.theta_d), np.float64(0.0), np.float64(self.theta_fa), np.float64(0.0),
                           detections.tested, per_cell=True)
