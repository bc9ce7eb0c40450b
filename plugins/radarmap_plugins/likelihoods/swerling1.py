"""The paper's measurement likelihood estimator (method.md 4): theta_d from each bin's SNR."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from radarmap import (
    BuildContext,
    CellMeasurements,
    Detections,
    EstimatesNoise,
    KnowsPdSlope,
    Likelihoods,
    ParameterError,
    TabulatesPd,
    check_range,
)

from .context_kernels import rates_of_bins
from .context_kernels import empty_bin_counts
from .contexts import CONTEXTS, context_of_bins, context_rates, count_false_alarms
from .peaks import non_peaks
from .swerling1_kernels import estimate_rows

#: With no detection to learn the targets' SNR from, the snr_prior mode assumes this (dB).
FALLBACK_PRIOR_SNR_DB = 13.0


def snr_estimate(power: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Mean-SNR estimate of every bin, ``S_hat = max(0, (s - mu_hat) / mu_hat)`` (paper eq. 16).

    Parameters
    ----------
    power : ndarray, shape (n_azimuths, n_bins)
        Whitened power ``s``, linear (not dB).
    noise : ndarray, broadcastable to the shape of ``power``
        The detector's noise estimate ``mu_hat``, in the units of ``power``, > 0 (0 gives an
        SNR of 0: a scan of zeros without a noise floor has no SNR to estimate).

    Returns
    -------
    ndarray, shape (n_azimuths, n_bins)
        Mean SNR estimate, linear (not dB), >= 0.
    """
    if np.min(noise, initial=np.inf) > 0.0:
        return np.maximum(power / noise - 1.0, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = np.maximum(power / noise - 1.0, 0.0)
    return np.where(np.broadcast_to(noise, snr.shape) > 0.0, snr, 0.0)


def snr_std(snr: np.ndarray, noise_relative_variance: np.ndarray) -> np.ndarray:
    """Standard deviation of the SNR estimate of one exponential sample over a noise estimate,
    ``(1 + S_hat) sqrt(1 + c_mu)`` with ``c_mu = Var(mu_hat) / mu^2`` (method.md 4).

    Parameters
    ----------
    snr : ndarray, any shape
        The SNR estimate ``S_hat``, linear (not dB), >= 0.
    noise_relative_variance : ndarray or float
        ``c_mu``, dimensionless, >= 0; broadcastable against ``snr``.

    Returns
    -------
    ndarray, the broadcast shape of the arguments
        Standard deviation of ``S_hat``, linear.
    """
    return (1.0 + snr) * np.sqrt(1.0 + np.asarray(noise_relative_variance))


def pd_and_slope(detector: object, snr: np.ndarray, detections: Detections) -> tuple[np.ndarray, np.ndarray]:
    """The detector's Swerling I Pd at ``snr`` and ``dPd/dS``, by a central difference when the
    detector does not give its slope (is not :class:`radarmap.KnowsPdSlope`).

    Parameters
    ----------
    detector : Detector
        The detector the decisions came from.
    snr : ndarray, shape (n_azimuths, n_bins)
        Mean SNR, linear (not dB), >= 0.
    detections : Detections
        The scan's detections, for the bins' own windows.

    Returns
    -------
    pd : ndarray, shape (n_azimuths, n_bins)
        Probability of detection, in [0, 1].
    slope : ndarray, shape (n_azimuths, n_bins)
        ``dPd / dS`` per unit of linear SNR.
    """
    if isinstance(detector, KnowsPdSlope):
        return detector.pd_slope(snr, detections)
    step = 1e-4 * (1.0 + snr)
    low = np.maximum(snr - step, 0.0)
    return detector.pd(snr, detections), (detector.pd(snr + step, detections) - detector.pd(low, detections)) / (
        snr + step - low)


def shadow(mask: np.ndarray, snr: np.ndarray, strong: float) -> np.ndarray:
    """Bins behind the first detection of SNR at least ``strong`` on their azimuth.

    Parameters
    ----------
    mask : ndarray of bool, shape (n_azimuths, n_bins)
        Detections.
    snr : ndarray, shape (n_azimuths, n_bins)
        SNR estimate, linear (not dB).
    strong : float
        SNR of a strong detection, linear (not dB).

    Returns
    -------
    ndarray of bool, shape (n_azimuths, n_bins)
        True beyond (not at) the first strong detection of each azimuth.
    """
    hit = mask & (snr >= strong)
    first = np.where(hit.any(axis=1), np.argmax(hit, axis=1), hit.shape[1])
    return np.arange(hit.shape[1]) > first[:, None]


def beta_std(mean: np.ndarray, relative: float) -> np.ndarray:
    """``relative * mean``, kept below the largest a Beta of that mean can have, ``sqrt(m (1 - m))``.

    Parameters
    ----------
    mean : ndarray, any shape
        Means of the Beta, in (0, 1).
    relative : float
        Standard deviation relative to the mean, > 0.

    Returns
    -------
    ndarray, shape of ``mean``
        Standard deviation, below ``sqrt(mean (1 - mean))``.
    """
    return np.minimum(relative * mean, 0.999 * np.sqrt(mean * (1.0 - mean)))


class Swerling1Likelihood:
    """theta_d from each bin's estimated SNR and the detector's own Swerling I curve; theta_fa
    the detector's Pfa, exact or uncertain (Beta), optionally learned from the map.

    ``non_detection: paper`` evaluates every bin's theta_d from its own SNR estimate, detected or
    not: a bin of noise has ``S_hat ~ 0`` and ``theta_d ~ theta_fa``, so a miss carries almost no
    evidence. ``snr_prior`` gives undetected bins the Pd of a typical target instead (the
    configured SNR, or the median SNR estimate of this scan's detections), except in the shadow
    behind the first strong detection of each azimuth, where they carry no information.
    """

    name: ClassVar[str] = "swerling1"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        non_detection : "paper" or "snr_prior"
        prior_snr_db : float or None
            snr_prior: the targets' mean SNR; None learns it from each scan's detections.
        shadow_snr_db : float or None
            snr_prior: misses behind the first detection at least this strong carry no
            information; None: no shadow.
        pfa_uncertainty : float or None
            Standard deviation of theta_fa relative to the detector's Pfa (a Beta around it);
            None: theta_fa is exact.
        adapt_pfa : bool
            Update that Beta with the detections in cells the map believes empty (its mean
            below ``empty_below``): a Beta-binomial count over their bins. Needs
            ``pfa_uncertainty``.
        empty_below : float
        pfa_contexts : bool
            Learn one theta_fa per context of a bin (method.md 11, :mod:`.contexts`): in the
            clear, in the shadow behind a strong detection, near the sensor; each as
            ``adapt_pfa`` does (which it needs), from the same prior, counted over bins.
        near_bins : int
            pfa_contexts: bins at the start of every azimuth that form the near context.
        context_snr_db : float
            pfa_contexts: a detection at least this strong (SNR estimate) casts the shadow
            context behind it.
        spread : "keep" or "peaks"
            ``peaks``: a detected bin that is not the strongest detected bin within
            ``peak_window`` is left out of the map (:mod:`.peaks`): one detection per return.
        peak_window : tuple of int
            spread peaks: the neighbourhood's half-widths, (range bins, azimuths).
        pd_curve : "tabulated" or "direct"
            How each bin's Pd and slope are evaluated: from the detector's tabulated curves in
            one compiled pass (within 1e-9 of its formula, method.md 9), where the detector
            tabulates them (:class:`radarmap.TabulatesPd`); or by the formula at every bin.
        """

        non_detection: Literal["paper", "snr_prior"] = "paper"
        prior_snr_db: float | None = None
        shadow_snr_db: float | None = 15.0
        pfa_uncertainty: float | None = None
        adapt_pfa: bool = False
        empty_below: float = 0.2
        pfa_contexts: bool = False
        near_bins: int = 100
        context_snr_db: float = 15.0
        spread: Literal["keep", "peaks"] = "keep"
        peak_window: tuple[int, int] = (2, 1)
        pd_curve: Literal["tabulated", "direct"] = "tabulated"

        def __post_init__(self) -> None:
            if self.pfa_uncertainty is not None:
                check_range("pfa_uncertainty", self.pfa_uncertainty, low=0.0, high=100.0, low_open=True)
            if self.adapt_pfa and self.pfa_uncertainty is None:
                raise ParameterError("adapt_pfa", "needs pfa_uncertainty, the spread of the prior it updates")
            check_range("empty_below", self.empty_below, low=0.0, high=0.5, low_open=True)
            check_range("near_bins", self.near_bins, low=0)
            if len(self.peak_window) != 2 or min(self.peak_window) < 0:
                raise ParameterError("peak_window", f"expected two half-widths >= 0 (range bins, azimuths), "
                                                    f"got {list(self.peak_window)}")
            if self.pfa_contexts and not self.adapt_pfa:
                raise ParameterError("pfa_contexts", "needs adapt_pfa: each context's rate is learned from the map")
            if self.pfa_contexts and self.non_detection == "snr_prior" and self.shadow_snr_db is not None:
                raise ParameterError("pfa_contexts", "the shadow's misses carry no information with snr_prior and a "
                                                     "shadow_snr_db, so its false alarms cannot be counted; set "
                                                     "shadow_snr_db: null")

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params
        # Beta counts of false alarms seen in believed-empty cells' bins (adapt_pfa)
        self.false_alarms = 0.0
        self.trials = 0.0
        self.prior_snr_used: list[float] = []
        # pfa_contexts: the counts per context (:data:`.contexts.CONTEXTS`), and the last scan's
        # contexts and detections (a tuple: not part of a checkpoint's state)
        self.context_false_alarms = np.zeros(len(CONTEXTS))
        self.context_trials = np.zeros(len(CONTEXTS))
        # (codes None: one rate for every bin, adapt_pfa alone)
        self._last_scan: tuple[np.ndarray | None, np.ndarray] | None = None
        # the pipeline feeds back the map's belief only to an estimator that learns from it
        self.feedback = self._count_false_alarms if params.adapt_pfa else None
        # snr_prior at a fixed prior SNR: the rows' prior per scan length, kept while the detector
        # gives the same curves (the same PdTable object; a dict: no checkpoint state)
        self._fixed_priors: dict[int, tuple[object, np.ndarray, np.ndarray]] = {}

    def _theta_fa(self, pfa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        if p.pfa_uncertainty is None:
            return pfa, np.zeros_like(pfa)
        std = beta_std(pfa, p.pfa_uncertainty)
        if not p.adapt_pfa or self.trials == 0:
            return pfa, std
        # the prior Beta(a0, b0) of mean pfa and this std, plus the counts seen
        common = pfa * (1.0 - pfa) / std**2 - 1.0
        a, b = pfa * common + self.false_alarms, (1.0 - pfa) * common + self.trials - self.false_alarms
        mean = a / (a + b)
        return mean, np.sqrt(a * b / ((a + b) ** 2 * (a + b + 1.0)))

    def estimate(self, power: np.ndarray, detections: Detections, detector: object) -> Likelihoods:
        """Likelihoods of every bin of a whitened scan.

        Parameters
        ----------
        power : ndarray, shape (n_azimuths, n_bins)
            Whitened power the detector decided on, linear (not dB).
        detections : Detections
            The detector's output on ``power``.
        detector : Detector
            The detector: its Swerling I curve (and slope, :class:`radarmap.KnowsPdSlope`) and,
            when it is :class:`radarmap.EstimatesNoise`, the spread of its noise estimate.

        Returns
        -------
        Likelihoods
            ``theta_d``, ``theta_d_std`` and ``informative`` of shape (n_azimuths, n_bins);
            ``theta_fa`` and ``theta_fa_std`` of the shape of ``detections.pfa`` (a scalar, or
            per bin).
        """
        p = self.params
        relative = detector.noise_relative_variance(detections) if isinstance(detector, EstimatesNoise) else 0.0
        tested = np.broadcast_to(detections.tested, power.shape[-1:])
        prior = strong = None
        if p.non_detection == "snr_prior":
            prior = self._prior(power, detections, detector, tested)
            if p.shadow_snr_db is not None:
                strong = 10.0 ** (p.shadow_snr_db / 10.0)
        if p.pfa_contexts:
            theta_fa, theta_fa_std = self._theta_fa_by_context(power, detections)
        else:
            theta_fa, theta_fa_std = self._theta_fa(np.asarray(detections.pfa, dtype=float))
            if p.adapt_pfa:
                self._last_scan = (None, detections.mask)
        if (p.pd_curve == "tabulated" and isinstance(detector, TabulatesPd)
                and np.shape(detections.noise_estimate) == power.shape):
            theta_d, theta_d_std, informative = estimate_rows(
                power, detections.noise_estimate, detections.mask, tested, detector.pd_table(detections),
                relative, prior, strong)
            informative = self._peaks(power, detections, informative)
            return Likelihoods(theta_d, theta_d_std, theta_fa, theta_fa_std, informative)
        snr = snr_estimate(power, detections.noise_estimate)
        theta_d, slope = pd_and_slope(detector, snr, detections)
        # an infinite SNR (power over a noise estimate that underflowed): Pd 1, flat, no spread
        with np.errstate(invalid="ignore"):
            theta_d_std = np.where(snr < np.inf, np.abs(slope) * snr_std(snr, relative), 0.0)
        informative = np.broadcast_to(tested, snr.shape)
        if prior is not None:
            missed = ~detections.mask & informative
            theta_d = np.where(missed, prior[0], theta_d)
            theta_d_std = np.where(missed, prior[1], theta_d_std)
            if strong is not None:
                informative = informative & ~(shadow(detections.mask, snr, strong) & missed)
        theta_d = np.clip(theta_d, 0.0, 1.0)
        return Likelihoods(theta_d, theta_d_std, theta_fa, theta_fa_std, self._peaks(power, detections, informative))

    def _peaks(self, power: np.ndarray, detections: Detections, informative: np.ndarray) -> np.ndarray:
        """spread peaks: the informative bins without the detections a stronger neighbour suppresses."""
        if self.params.spread == "keep":
            return informative
        range_bins, azimuths = self.params.peak_window
        return informative & ~non_peaks(power, detections.mask, range_bins, azimuths)

    def _prior(self, power: np.ndarray, detections: Detections, detector: object,
               tested: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """snr_prior: the Pd of missed bins and its spread, per bin of the row (n_bins,); read-only
        arrays, shared between scans when the prior SNR is fixed."""
        p = self.params
        if p.prior_snr_db is not None:
            prior_db = p.prior_snr_db
        else:
            detected = detections.mask & tested
            noise = np.broadcast_to(detections.noise_estimate, power.shape)
            detected_snr = snr_estimate(power[detected], noise[detected])
            # between -30 and +300 dB: an infinite SNR (an underflowed noise estimate) is no prior
            prior_db = (10.0 * math.log10(min(max(float(np.median(detected_snr)), 1e-3), 1e30)) if detected_snr.size
                        else FALLBACK_PRIOR_SNR_DB)
        self.prior_snr_used.append(prior_db)
        table = None
        if p.prior_snr_db is not None and p.pd_curve == "tabulated" and isinstance(detector, TabulatesPd):
            table = detector.pd_table(detections)
            cached = self._fixed_priors.get(power.shape[-1])
            if cached is not None and cached[0] is table:
                return cached[1], cached[2]
        prior = np.full(power.shape[-1], 10.0 ** (prior_db / 10.0))
        prior_pd, prior_slope = pd_and_slope(detector, prior, detections)
        # the prior SNR is uncertain by its own size (first order)
        result = np.broadcast_to(prior_pd, prior.shape), np.abs(prior_slope) * prior
        if table is not None:
            result[1].setflags(write=False)
            self._fixed_priors[power.shape[-1]] = (table, *result)
        return result

    def _theta_fa_by_context(self, power: np.ndarray, detections: Detections) -> tuple[np.ndarray, np.ndarray]:
        """pfa_contexts: every bin's theta_fa and its spread, from its context's counts."""
        p = self.params
        codes = context_of_bins(power, detections.noise_estimate, detections.mask, p.near_bins,
                                10.0 ** (p.context_snr_db / 10.0))
        self._last_scan = (codes, detections.mask)
        pfa = np.broadcast_to(np.asarray(detections.pfa, dtype=float), power.shape[-1:])
        mean, std = context_rates(self.context_false_alarms, self.context_trials, pfa,
                                  beta_std(pfa, p.pfa_uncertainty))
        return rates_of_bins(codes, mean, std)                 # each (n_contexts, n_bins)

    def _count_false_alarms(self, measurements: CellMeasurements, prior_mean: np.ndarray) -> None:
        """Count the last scan's bins, and its detected bins, in the cells the map believed
        empty before this scan (adapt_pfa): each bin once, in the cell of its centre; per
        context with pfa_contexts.

        Parameters
        ----------
        measurements : CellMeasurements
            The scan's cell measurements, shape (n,) each, with ``of_bin``.
        prior_mean : ndarray, shape (n,)
            Occupancy of ``measurements.cells`` before this scan.
        """
        what = "pfa_contexts" if self.params.pfa_contexts else "adapt_pfa"
        if measurements.of_bin is None:
            raise ValueError(f"{what} counts bins: the measurements must say each bin's cell "
                             "(project_to_grid(..., index_bins=True))")
        if self._last_scan is None:
            raise ValueError(f"{what}: feedback before any scan was estimated")
        codes, mask = self._last_scan
        if codes is not None:
            count_false_alarms(self.context_false_alarms, self.context_trials, measurements.of_bin, prior_mean,
                               mask, codes, self.params.empty_below)
            return
        trials, false_alarms = empty_bin_counts(measurements.of_bin, np.asarray(prior_mean, dtype=float), mask,
                                                np.zeros(mask.shape, dtype=np.int8), float(self.params.empty_below), 1)
        self.false_alarms += float(false_alarms[0])
        self.trials += float(trials[0])

    def report(self) -> dict[str, object]:
        """What the run's ``run.json`` says about this estimator.

        Returns
        -------
        dict
            ``non_detection``; ``prior_snr_db_mean`` (dB) in the snr_prior mode;
            ``false_alarms_counted``, ``bins_counted`` and ``empirical_pfa`` with ``adapt_pfa``,
            under ``contexts`` per context with ``pfa_contexts``.
        """
        out: dict[str, object] = {"non_detection": self.params.non_detection}
        if self.prior_snr_used:
            out["prior_snr_db_mean"] = float(np.mean(self.prior_snr_used))
        if self.params.adapt_pfa and not self.params.pfa_contexts:
            out.update(false_alarms_counted=self.false_alarms, bins_counted=self.trials,
                       empirical_pfa=self.false_alarms / self.trials if self.trials else None)
        if self.params.pfa_contexts:
            out["contexts"] = {
                name: {"bins_counted": float(self.context_trials[i]),
                       "false_alarms_counted": float(self.context_false_alarms[i]),
                       "empirical_pfa": (float(self.context_false_alarms[i] / self.context_trials[i])
                                         if self.context_trials[i] else None)}
                for i, name in enumerate(CONTEXTS)}
        return out
