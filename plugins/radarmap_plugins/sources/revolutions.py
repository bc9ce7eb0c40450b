"""Assembling per-azimuth radar rows into complete revolutions (navtech-protocol.md 8.1 step 6)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from radarmap.formats import oxford


@dataclass(frozen=True)
class Revolution:
    """The rows of one revolution, sorted by azimuth index.

    Attributes
    ----------
    indices : ndarray of int, shape (n_rows,)
        Azimuth index of each row, ``encoder * azimuth_samples // encoder_size``, increasing.
    encoders : ndarray of int, shape (n_rows,)
    timestamps_us : ndarray of int64, shape (n_rows,)
    counts : ndarray of uint8 or uint16, shape (n_rows, n_bins)
    missing : int
        Azimuth indices of the revolution that no row filled.
    """

    indices: np.ndarray
    encoders: np.ndarray
    timestamps_us: np.ndarray
    counts: np.ndarray
    missing: int


@dataclass
class RevolutionAssembler:
    """Collect rows as they arrive and hand back each revolution once it is complete.

    A revolution ends when the encoder count decreases (the wrap) or when its last azimuth
    index arrives. It is passed on only if at most ``max_missing`` of its ``azimuth_samples``
    indices are absent; otherwise it is dropped and counted, so a revolution joined in the
    middle, or cut by a lost connection (:meth:`abandon`), never becomes a scan. A second row
    with an index already filled is a duplicate and is dropped.

    Attributes
    ----------
    revolutions_dropped, azimuths_missing, duplicate_rows : int
        Counts over the assembler's life; ``azimuths_missing`` sums over the revolutions passed on.
    """

    azimuth_samples: int
    encoder_size: int
    max_missing: int = 0
    revolutions_dropped: int = 0
    azimuths_missing: int = 0
    duplicate_rows: int = 0
    _rows: dict[int, tuple[int, int, np.ndarray]] = field(default_factory=dict, repr=False)
    _previous_encoder: int | None = field(default=None, repr=False)

    def add(self, encoder: int, timestamp_us: int, counts: np.ndarray) -> Revolution | None:
        """Add one row; return the revolution it completes, or None.

        Parameters
        ----------
        encoder : int
            Encoder count of the row, 0 to ``encoder_size - 1``.
        timestamp_us : int
        counts : ndarray, shape (n_bins,)
        """
        finished = None
        if self._previous_encoder is not None and encoder < self._previous_encoder:
            finished = self._close()
        self._previous_encoder = encoder
        index = encoder * self.azimuth_samples // self.encoder_size
        if index in self._rows:
            self.duplicate_rows += 1
        else:
            self._rows[index] = (encoder, timestamp_us, counts)
        if index == self.azimuth_samples - 1:
            last = self._close()
            self._previous_encoder = None
            return last if finished is None else finished
        return finished

    def abandon(self) -> None:
        """Drop the revolution in progress (the stream broke); count it if it had rows."""
        if self._rows:
            self.revolutions_dropped += 1
        self._rows = {}
        self._previous_encoder = None

    def _close(self) -> Revolution | None:
        rows, self._rows = self._rows, {}
        if not rows:
            return None
        missing = self.azimuth_samples - len(rows)
        if missing > self.max_missing:
            self.revolutions_dropped += 1
            return None
        self.azimuths_missing += missing
        order = sorted(rows)
        return Revolution(indices=np.array(order),
                          encoders=np.array([rows[i][0] for i in order]),
                          timestamps_us=np.array([rows[i][1] for i in order], dtype=np.int64),
                          counts=np.stack([rows[i][2] for i in order]),
                          missing=missing)


def counts_to_power(counts: np.ndarray, db_per_count: float, db_per_count_16bit: float) -> np.ndarray:
    """Sensor counts (uint8 or uint16) to linear power, ``10 ** (count * dB per count / 10)``, shape kept."""
    if counts.dtype == np.uint8:
        return oxford.counts_to_power(counts, db_per_count)
    return 10.0 ** (counts * db_per_count_16bit / 10.0)
