"""CFAR detectors along range: cell averaging (CA), ordered statistic (OS), smallest-of (SO)
and greatest-of (GO). method.md section 3 gives the mathematics.

The threshold factor, ``factor`` throughout this package (method.md's ``alpha`` for CA and
``T`` for OS, SO and GO; the ``threshold_factor`` parameter), is the dimensionless multiplier of
a detector's statistic: a bin is detected where its power exceeds ``factor * statistic``.

Every bin's threshold factor is computed for the reference cells that bin actually has, so the
design Pfa holds at the ends of the scan too. The noise estimate reported per bin is an
unbiased estimate of the mean noise power (the detector's statistic divided by its mean in unit
noise), as the likelihood estimator's SNR estimate needs; the threshold is the factor times
the statistic.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from radarmap import BuildContext, ConfigError, Detections, check_range

from . import cfar_theory as theory
from .curves import PdTable, tabulate
from .decisions import decide
from .levels import ordered_statistic_of_levels, quantize
from .windows import (
    CELL_AVERAGING,
    GREATEST_OF,
    SMALLEST_OF,
    half_window_statistic,
    ordered_statistic,
    window_sizes,
)

#: Positive whitened values below this percentile set the "auto" noise floor.
AUTO_FLOOR_PERCENTILE = 1.0
#: Every this-many-th value is used to find it (the percentile of 1.5 M values, cheaply).
AUTO_FLOOR_STRIDE = 97


@dataclass(frozen=True)
class WindowGeometry:
    """Per-bin window sizes and threshold factors of one detector for scans of ``n_bins`` bins.

    Attributes
    ----------
    leading, lagging, n_reference : ndarray of int, shape (n_bins,)
    tested : ndarray of bool, shape (n_bins,)
    factor : ndarray, shape (n_bins,)
        Threshold factor: the dimensionless multiplier of the detector's statistic (inf where
        a bin has no reference cell).
    mean_of_statistic : ndarray, shape (n_bins,)
        ``E[statistic] / mu`` in noise: divides the statistic into a noise-power estimate.
    pfa : ndarray, shape (n_bins,)
        False-alarm probability of every bin.
    rank_index : ndarray of int, shape (n_bins,)
        OS only: the 0-based rank used at each bin.
    """

    leading: np.ndarray
    lagging: np.ndarray
    n_reference: np.ndarray
    tested: np.ndarray
    factor: np.ndarray
    mean_of_statistic: np.ndarray
    pfa: np.ndarray
    rank_index: np.ndarray


class CFARDetector:
    """Shared machinery; subclasses give the statistic and its theory."""

    name: ClassVar[str] = ""

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        pfa : float
            Design probability of false alarm of every tested bin, in (0, 1).
        n_train, n_guard : int
            Reference and guard cells on each side of the cell under test.
        min_reference : int or None
            Bins with fewer reference cells are not tested (no detection, no information);
            None: ``n_train``, so every bin of a scan longer than the window is tested.
        noise_floor : float, "auto" or None
            Lower bound on the noise estimate, in whitened power: "auto" takes the 1st
            percentile of the scan's positive values (the clip level of clipped data); None
            applies none. The number of bins raised to it is reported.
        threshold_factor : float or None
            A custom factor instead of the one derived from ``pfa`` (as MATLAB's 'Custom');
            the resulting Pfa of every bin is then computed and reported.
        """

        pfa: float = 1.0e-6
        n_train: int = 20
        n_guard: int = 2
        min_reference: int | None = None
        noise_floor: float | Literal["auto"] | None = "auto"
        threshold_factor: float | None = None

        def __post_init__(self) -> None:
            check_range("pfa", self.pfa, low=0.0, high=1.0, low_open=True, high_open=True)
            check_range("n_train", self.n_train, low=1, high=10_000)
            check_range("n_guard", self.n_guard, low=0, high=10_000)
            if self.min_reference is not None:
                check_range("min_reference", self.min_reference, low=1, high=2 * self.n_train)
            if isinstance(self.noise_floor, float):
                check_range("noise_floor", self.noise_floor, low=0.0, low_open=True)
            if self.threshold_factor is not None:
                check_range("threshold_factor", self.threshold_factor, low=0.0, low_open=True)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params
        self.pfa = params.pfa
        self.n_floored = 0
        self._geometries: dict[int, WindowGeometry] = {}
        self._relative_variances: dict[int, tuple[WindowGeometry, np.ndarray]] = {}
        self._tables: dict[int, PdTable] = {}
        n = np.array([params.n_train])
        self._full_window = self._complete(n, n)

    # -- what a subclass provides ---------------------------------------------------------

    def _statistic(self, power: np.ndarray, geometry: WindowGeometry) -> np.ndarray:
        raise NotImplementedError

    def _pfa(self, factor: np.ndarray, g: WindowGeometry) -> np.ndarray:
        raise NotImplementedError

    def _pfa_slope(self, factor: np.ndarray, g: WindowGeometry) -> tuple[np.ndarray, np.ndarray]:
        """The false-alarm curve and its derivative in the factor (by a central difference
        unless a subclass knows it in closed form)."""
        step = 1e-6 * np.maximum(factor, 1e-12)
        return self._pfa(factor, g), (self._pfa(factor + step, g) - self._pfa(factor - step, g)) / (2.0 * step)

    def _factors(self, g: WindowGeometry) -> np.ndarray:
        raise NotImplementedError

    def _mean_of_statistic(self, g: WindowGeometry) -> np.ndarray:
        raise NotImplementedError

    def _rank_index(self, n_reference: np.ndarray) -> np.ndarray:
        return np.zeros(n_reference.shape, dtype=np.int64)

    def noise_relative_variance(self, detections: Detections | None = None) -> np.ndarray:
        """``Var(mu_hat) / mu^2`` of the noise estimate at every bin (the full window if None).

        Parameters
        ----------
        detections : Detections or None
            A scan this detector detected on, for its bins' own windows; None for the full
            window of ``2 n_train`` cells.

        Returns
        -------
        ndarray, shape (n_bins,), or (1,) for None
            Relative variance of the noise estimate, dimensionless, > 0; read-only (computed
            once per window geometry).
        """
        g = self._window_of(detections)
        known = self._relative_variances.get(id(g))
        if known is None or known[0] is not g:
            values = np.asarray(self._relative_variance(g))
            values.flags.writeable = False
            known = self._relative_variances[id(g)] = (g, values)
        return known[1]

    def _relative_variance(self, g: WindowGeometry) -> np.ndarray:
        """The detector's own formula, per bin of the windows ``g``."""
        raise NotImplementedError

    # -- the shared part -------------------------------------------------------------------

    def geometry(self, n_bins: int) -> WindowGeometry:
        """Window sizes and threshold factors for scans of ``n_bins`` bins (computed once per length).

        Parameters
        ----------
        n_bins : int
            Range bins per azimuth.

        Returns
        -------
        WindowGeometry
            Per-bin arrays of shape (n_bins,).

        Raises
        ------
        ConfigError
            If the window of ``2 (n_train + n_guard) + 1`` bins is longer than the scan.
        """
        if n_bins not in self._geometries:
            p = self.params
            if 2 * (p.n_train + p.n_guard) + 1 > n_bins:
                raise ConfigError(f"detector.n_train: the window of 2 x (n_train + n_guard) + 1 = "
                                  f"{2 * (p.n_train + p.n_guard) + 1} bins is longer than the scan "
                                  f"({n_bins} bins)")
            self._geometries[n_bins] = self._complete(*window_sizes(n_bins, p.n_train, p.n_guard))
        return self._geometries[n_bins]

    def _complete(self, leading: np.ndarray, lagging: np.ndarray) -> WindowGeometry:
        p = self.params
        n_reference = leading + lagging
        g = WindowGeometry(leading, lagging, n_reference, n_reference >= (p.min_reference or p.n_train),
                           factor=np.zeros(n_reference.shape), mean_of_statistic=np.ones(n_reference.shape),
                           pfa=np.full(n_reference.shape, p.pfa), rank_index=self._rank_index(np.maximum(n_reference, 1)))
        if p.threshold_factor is None:
            g = dataclasses.replace(g, factor=self._factors(g))
        else:
            g = dataclasses.replace(g, factor=np.full(n_reference.shape, p.threshold_factor))
            g = dataclasses.replace(g, pfa=self._pfa(g.factor, g))
        return dataclasses.replace(g, mean_of_statistic=self._mean_of_statistic(g))

    def _distinct(self, g: WindowGeometry, solve) -> np.ndarray:
        """Solve for the factor once per distinct window shape; map it to every bin.

        Raises
        ------
        ConfigError
            If a tested bin's window cannot reach the design Pfa (an untested one gets an
            infinite factor): the message names the fewest reference cells that can.
        """
        keys = np.stack([g.leading, g.lagging, g.rank_index], axis=1)
        unique, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        tested = np.zeros(len(unique), dtype=bool)
        np.logical_or.at(tested, inverse, g.tested)
        values, unreachable = np.full(len(unique), np.inf), []
        for i, (n1, n2, r) in enumerate(unique):
            if n1 + n2 > 0:
                try:
                    values[i] = solve(int(n1), int(n2), int(r))
                except theory.UnreachablePfa as exc:
                    if tested[i]:
                        unreachable.append((int(n1), int(n2), str(exc)))
        if unreachable:
            n1, n2, reason = max(unreachable, key=lambda shape: shape[0] + shape[1])
            fewest = n1 + n2 + 1
            remedy = (f"test only the bins with at least {fewest} reference cells (detector.min_reference: "
                      f"{fewest}), or design for a larger pfa" if fewest <= 2 * self.params.n_train
                      else "design for a larger pfa")
            raise ConfigError(f"detector.pfa: {self.params.pfa:g} is out of reach of {self.name}-CFAR's window of "
                              f"{n1} leading and {n2} lagging cells, at the scan's ends ({reason}); {remedy}")
        return values[inverse]

    def detect(self, power: np.ndarray) -> Detections:
        """Detect on whitened power.

        Parameters
        ----------
        power : ndarray, shape (n_azimuths, n_bins)
            Whitened power (unit-scale exponential in noise), linear (not dB).

        Returns
        -------
        Detections
            ``mask``, ``threshold`` and ``noise_estimate`` of shape (n_azimuths, n_bins), the
            last two in whitened power; ``n_reference``, ``tested`` and ``n_leading`` of shape
            (n_bins,); ``pfa`` the design value, or per bin (n_bins,) with a custom
            ``threshold_factor``.
        """
        g = self.geometry(power.shape[1])
        power = np.ascontiguousarray(power, dtype=np.float64)
        noise, threshold, mask, n_floored = decide(power, self._statistic(power, g), g.mean_of_statistic,
                                                   g.factor, g.tested, self._floor(power))
        self.n_floored += n_floored
        return Detections(
            mask=mask,
            threshold=threshold,
            noise_estimate=noise,
            n_reference=g.n_reference,
            tested=g.tested,
            pfa=self.pfa if self.params.threshold_factor is None else g.pfa,
            n_floored=n_floored,
            n_leading=g.leading,
        )

    def report(self) -> dict[str, object]:
        """What the run's ``run.json`` says about this detector.

        Returns
        -------
        dict
            ``bins_floored`` (int, tested bins raised to the noise floor so far) and
            ``noise_floor`` (the parameter).
        """
        return {"bins_floored": self.n_floored, "noise_floor": self.params.noise_floor}

    def _floor(self, power: np.ndarray) -> float | None:
        floor = self.params.noise_floor
        if floor != "auto":
            return floor
        sample = power.ravel()[::AUTO_FLOOR_STRIDE]
        positive = sample[sample > 0]
        if not positive.size:
            # the sample all zeros (a scan of zeros, or a few non-zero bins between its stride):
            # the scan's own positive values, else the least positive number (no zero estimate,
            # whose threshold of 0 would detect every non-zero bin)
            positive = power[power > 0]
        return float(np.percentile(positive, AUTO_FLOOR_PERCENTILE)) if positive.size else float(np.finfo(float).tiny)

    def _window_of(self, detections: Detections | None) -> WindowGeometry:
        return self._full_window if detections is None else self.geometry(detections.mask.shape[-1])

    def pd(self, snr: np.ndarray, detections: Detections | None = None) -> np.ndarray:
        """Swerling I probability of detection at mean SNR ``snr``: per bin of the scan
        ``detections`` came from (0 where not tested), or for the full window when
        ``detections`` is None.

        Parameters
        ----------
        snr : ndarray
            Mean signal-to-noise ratio, linear (not dB), >= 0; broadcastable to
            (n_azimuths, n_bins) with ``detections``, any shape without.
        detections : Detections or None
            A scan this detector detected on, for its bins' own windows; None for the full
            window of ``2 n_train`` cells.

        Returns
        -------
        ndarray, the broadcast shape of ``snr`` and (n_bins,), or of ``snr`` and (1,)
            Probability of detection, in [0, 1].
        """
        g = self._window_of(detections)
        pd = self._pfa(g.factor / (1.0 + np.asarray(snr, dtype=float)), g)
        return np.where(g.tested, pd, 0.0)

    def pd_slope(self, snr: np.ndarray, detections: Detections | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``pd`` and its derivative in ``snr``: with ``x = factor / (1 + S)`` and ``F`` the
        false-alarm curve, ``dPd/dS = -F'(x) x / (1 + S)``.

        Parameters
        ----------
        snr : ndarray
            Mean signal-to-noise ratio, linear (not dB), >= 0; as :meth:`pd` takes it.
        detections : Detections or None
            As :meth:`pd` takes it.

        Returns
        -------
        pd : ndarray, the shape :meth:`pd` returns
            Probability of detection, in [0, 1] (0 where not tested).
        slope : ndarray, the same shape
            ``dPd / dS`` per unit of linear SNR, >= 0 (0 where not tested).
        """
        return self._pd_slope_of(self._window_of(detections), snr)

    def _pd_slope_of(self, g: WindowGeometry, snr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        one_plus = 1.0 + np.asarray(snr, dtype=float)
        x = g.factor / one_plus
        pd, slope = self._pfa_slope(x, g)
        return np.where(g.tested, pd, 0.0), np.where(g.tested, -slope * x / one_plus, 0.0)

    def pd_table(self, detections: Detections | None = None) -> PdTable:
        """The Swerling I curves of the scan's distinct windows, tabulated (method.md 9).

        Parameters
        ----------
        detections : Detections or None
            A scan this detector detected on, for its bins' own windows; None for the full
            window alone.

        Returns
        -------
        PdTable
            One row per distinct window (cells on each side, rank), made once per scan length.
        """
        g = self._window_of(detections)
        n_bins = g.n_reference.size
        if n_bins not in self._tables:
            keys = np.stack([g.leading, g.lagging, g.rank_index], axis=1)
            _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)

            def curve(snr: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
                one = [first[window]]
                sub = WindowGeometry(*(getattr(g, f.name)[one] for f in dataclasses.fields(WindowGeometry)))
                return self._pd_slope_of(sub, snr)

            exact_slope = type(self)._pfa_slope is not CFARDetector._pfa_slope
            self._tables[n_bins] = tabulate(curve, inverse.ravel(), first.size, exact_slope=exact_slope)
        return self._tables[n_bins]


class CellAveragingCFAR(CFARDetector):
    """CA-CFAR: threshold ``factor * mean(reference cells)``, ``factor = N (Pfa^(-1/N) - 1)``."""

    name: ClassVar[str] = "ca"
    Params = CFARDetector.Params

    def _statistic(self, power, g):
        return half_window_statistic(power, self.params.n_train, self.params.n_guard, CELL_AVERAGING)

    def _factors(self, g):
        return theory.ca_factor(self.params.pfa, g.n_reference)

    def _pfa(self, factor, g):
        return theory.ca_pfa(factor, np.maximum(g.n_reference, 1))

    def _pfa_slope(self, factor, g):
        n = np.maximum(g.n_reference, 1)
        pfa = theory.ca_pfa(factor, n)
        return pfa, -pfa / (1.0 + factor / n)

    def _mean_of_statistic(self, g):
        return np.ones(g.n_reference.shape)

    def _relative_variance(self, g):
        return theory.ca_noise_relative_variance(np.maximum(g.n_reference, 1))


class OrderedStatisticCFAR(CFARDetector):
    """OS-CFAR (Rohling 1983): threshold ``factor * x_(k)``, the ``k``-th smallest reference cell.

    At the ends of the scan, where fewer than ``N = 2 n_train`` cells exist, the rank is scaled
    with the count, ``round(k n / N)`` (at least 1), and ``factor`` solved for that ``(n, k)``.
    """

    name: ClassVar[str] = "os"

    @dataclass(frozen=True)
    class Params(CFARDetector.Params):
        """
        Attributes
        ----------
        rank : int or None
            1-based rank ``k`` in the full window of ``2 n_train`` cells; None: ``round(0.75 N)``.
        """

        rank: int | None = None

        def __post_init__(self) -> None:
            super().__post_init__()
            if self.rank is not None:
                check_range("rank", self.rank, low=1, high=2 * self.n_train)

    @property
    def rank(self) -> int:
        """The 1-based rank ``k`` in the full window of ``2 n_train`` cells (``params.rank``,
        or ``round(0.75 N)`` when that is None)."""
        n = 2 * self.params.n_train
        return self.params.rank if self.params.rank is not None else max(1, round(0.75 * n))

    def _rank_index(self, n_reference):
        full = 2 * self.params.n_train
        k = np.clip(np.rint(self.rank * n_reference / full).astype(np.int64), 1, n_reference)
        return k - 1

    def _statistic(self, power, g):
        # 8-bit counts, whitened, have at most 256 values: rank by a sliding histogram of them
        levels = quantize(power)
        if levels is not None:
            return ordered_statistic_of_levels(*levels, self.params.n_train, self.params.n_guard, g.rank_index)
        return ordered_statistic(power, self.params.n_train, self.params.n_guard, g.rank_index)

    def _factors(self, g):
        return self._distinct(g, lambda n1, n2, r: theory.os_factor(self.params.pfa, n1 + n2, r + 1))

    def _pfa(self, factor, g):
        return np.exp(theory.os_log_pfa(factor, np.maximum(g.n_reference, 1), g.rank_index + 1))

    def _pfa_slope(self, factor, g):
        pfa, slope = theory.os_pfa_slope(factor, np.maximum(g.n_reference, 1), g.rank_index + 1)
        return pfa, slope

    def _mean_of_statistic(self, g):
        # E[x_(k)] / mu = sum_{i<k} 1 / (n - i)
        n, k = np.maximum(g.n_reference, 1).astype(float), g.rank_index + 1
        total = np.zeros(n.shape)
        for i in range(int(k.max(initial=0))):
            total += np.where(i < k, 1.0 / np.maximum(n - i, 1.0), 0.0)
        return total

    def _relative_variance(self, g):
        return theory.os_noise_relative_variance(np.maximum(g.n_reference, 1), g.rank_index + 1)


class _HalfWindowCFAR(CFARDetector):
    greatest: ClassVar[bool] = False
    Params = CFARDetector.Params

    def _statistic(self, power, g):
        kind = GREATEST_OF if self.greatest else SMALLEST_OF
        return half_window_statistic(power, self.params.n_train, self.params.n_guard, kind)

    def _factors(self, g):
        solve = theory.go_factor if self.greatest else theory.so_factor
        return self._distinct(g, lambda n1, n2, r: solve(self.params.pfa, n1, n2))

    def _pfa(self, factor, g):
        curve = theory.go_pfa if self.greatest else theory.so_pfa
        return curve(factor, g.leading, g.lagging)

    def _mean_of_statistic(self, g):
        both = (g.leading > 0) & (g.lagging > 0)
        n1, n2 = np.where(both, g.leading, 1), np.where(both, g.lagging, 1)
        smallest = theory.min_of_means_moment(1, n1, n2)
        return np.where(both, 2.0 - smallest if self.greatest else smallest, 1.0)

    def _relative_variance(self, g):
        return theory.so_go_noise_relative_variance(g.leading, g.lagging, self.greatest)


class SmallestOfCFAR(_HalfWindowCFAR):
    """SO-CFAR: threshold on the smaller of the two half-window means (keeps targets next to
    other targets, loses more in clutter edges)."""

    name: ClassVar[str] = "so"
    greatest = False


class GreatestOfCFAR(_HalfWindowCFAR):
    """GO-CFAR: threshold on the larger of the two half-window means (controls false alarms
    at clutter edges)."""

    name: ClassVar[str] = "go"
    greatest = True
