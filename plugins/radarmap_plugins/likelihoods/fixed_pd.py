"""Deterministic likelihoods: a configured probability of detection, the detector's design Pfa."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from radarmap import BuildContext, ConfigError, Detections, Likelihoods, check_range


class FixedPdLikelihood:
    """``theta_d = pd`` for every bin and ``theta_fa`` = the detector's design Pfa, both exact.

    This is the classical occupancy-grid assumption the paper argues against: every detection
    is trusted alike, whatever its signal-to-noise ratio. Bins the detector could not test
    carry no information.
    """

    name: ClassVar[str] = "fixed_pd"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        pd : float
            Probability of detection of an occupied cell's bin, in (0, 1).
        """

        pd: float = 0.8

        def __post_init__(self) -> None:
            check_range("pd", self.pd, low=0.0, high=1.0, low_open=True, high_open=True)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params

    def _check(self, pfa: np.ndarray) -> None:
        if self.params.pd <= np.max(pfa):
            raise ConfigError(f"likelihood.pd: {self.params.pd:g} is not above the detector's pfa "
                              f"{np.max(pfa):g}, so a detection would not be evidence of occupancy")

    def validate(self, pipeline: object) -> None:
        """Check ``pd`` against the detector's design Pfa when the pipeline is built.

        Parameters
        ----------
        pipeline : radarmap.pipeline.Pipeline
            The assembled pipeline; its ``detector`` has ``pfa`` (every detector has).

        Returns
        -------
        None

        Raises
        ------
        ConfigError
            If ``pd`` is not above the detector's Pfa.
        """
        self._check(np.asarray(pipeline.detector.pfa, dtype=float))

    def estimate(self, power: np.ndarray, detections: Detections, detector: object) -> Likelihoods:
        """Likelihoods of every bin of a scan.

        Parameters
        ----------
        power : ndarray, shape (n_azimuths, n_bins)
            Whitened power (unused).
        detections : Detections
            The detector's output on the scan: its ``pfa`` and ``tested``.
        detector : Detector
            Unused.

        Returns
        -------
        Likelihoods
            ``theta_d`` the scalar ``pd``; ``theta_fa`` the detections' ``pfa`` (a scalar or per
            bin); both standard deviations 0; ``informative`` the detections' ``tested``.

        Raises
        ------
        ConfigError
            If ``pd`` is not above the detections' Pfa.
        """
        pfa = np.asarray(detections.pfa, dtype=float)
        self._check(pfa)
        return Likelihoods(
            theta_d=np.float64(self.params.pd),
            theta_d_std=np.float64(0.0),
            theta_fa=pfa,
            theta_fa_std=np.float64(0.0),
            informative=detections.tested,
        )
