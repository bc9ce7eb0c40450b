"""Assembling per-azimuth radar rows into revolutions (navtech-protocol.md 8.1 step 6).

Each row goes to azimuth index ``encoder * azimuth_samples // encoder_size`` (the row rule of
the Boreas recorder), and a revolution ends where the encoder count decreases (the wrap). One
:class:`RevolutionAssembler` serves the live radar and recordings; ``strict`` chooses how it
treats what breaks that rule:

- tolerant (the live radar, ``strict=False``): a revolution also ends at its last azimuth
  index, so it is passed on without waiting for the next one; a second row on a filled index
  is dropped and counted.
- strict (a recording, ``strict=True``): a revolution ends only at a wrap or at the end of
  the data, so that a second row on the last index is caught too; such a row, a time that goes
  back within a revolution, an encoder count out of range and a change in the bins raise
  :class:`radarmap.DataError` naming the message and field (or, with ``on_error``, are handed
  to it and cost their revolution).

In both, a revolution with more than ``max_missing`` azimuths absent is not passed on, and
:class:`RevolutionTally` counts it: among ``revolutions_dropped`` when it lay between two
revolution boundaries, among ``partial_revolutions`` when it did not (the stream was joined
mid-turn, cut by :meth:`RevolutionAssembler.abandon`, or ended).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from radarmap import DataError


@dataclass(frozen=True)
class Revolution:
    """The rows of one revolution, in azimuth-index order.

    Attributes
    ----------
    indices : ndarray of int64, shape (n_rows,)
        Azimuth index of each row, increasing; ``n_rows`` is ``azimuth_samples - missing``.
    encoders : ndarray of int64, shape (n_rows,)
        Encoder count of each row.
    timestamps_us : ndarray of int64, shape (n_rows,)
        UNIX time of each row, microseconds.
    counts : ndarray of uint8 or uint16, shape (n_rows, n_bins)
        Power on the sensor's logarithmic scale.
    missing : int
        Azimuth indices of the revolution that no row filled.
    first_message, last_message : int or None
        Indices of the messages that began and ended it, where the rows came with them.
    """

    indices: np.ndarray
    encoders: np.ndarray
    timestamps_us: np.ndarray
    counts: np.ndarray
    missing: int
    first_message: int | None = None
    last_message: int | None = None


@dataclass
class RevolutionTally:
    """What an assembler did not pass on, over its life.

    Attributes
    ----------
    revolutions_dropped : int
        Revolutions with more than ``max_missing`` azimuths absent that began and ended at a
        revolution boundary.
    partial_revolutions : int
        Revolutions with more than ``max_missing`` azimuths absent at an edge of the stream:
        joined mid-turn, cut by :meth:`RevolutionAssembler.abandon`, or ended by the data.
    azimuths_missing : int
        Azimuth indices absent from the revolutions passed on.
    azimuths_missing_dropped : int
        Azimuth indices absent from the ``revolutions_dropped``.
    duplicate_rows : int
        Rows dropped because their azimuth index was filled already (tolerant mode).
    first_dropped : tuple of int or None
        The first and last message of the first of the ``revolutions_dropped``.
    azimuth_samples : int or None
        The azimuths per revolution the assembly used, once known.
    """

    revolutions_dropped: int = 0
    partial_revolutions: int = 0
    azimuths_missing: int = 0
    azimuths_missing_dropped: int = 0
    duplicate_rows: int = 0
    first_dropped: tuple[int, int] | None = None
    azimuth_samples: int | None = None


@dataclass(frozen=True)
class RowFields:
    """Names of a message's fields, for the errors of strict assembly.

    Attributes
    ----------
    encoder, time, bins : str
        The fields holding the encoder count, the time and the bins.
    """

    encoder: str = "encoder"
    time: str = "time"
    bins: str = "bins"


def _where(message: int | None, row: int | None) -> str:
    """How errors name a row when the caller does not say: ``message 3, row 2``."""
    parts = ([] if message is None else [f"message {message}"]) + ([] if row is None else [f"row {row}"])
    return ", ".join(parts) or "a row"


@dataclass
class _Building:
    """The revolution being filled: one slot per azimuth index."""

    counts: np.ndarray
    encoders: np.ndarray
    timestamps_us: np.ndarray
    filled: np.ndarray
    source_message: np.ndarray
    first_message: int | None
    bounded: bool                        # it began at a revolution boundary, not mid-turn
    last_message: int | None = None
    last_time_us: int = -(2**63)
    spoiled: bool = False                # a bad message fell into it (``on_error`` given)


class RevolutionAssembler:
    """Collect rows as they arrive and hand back each revolution once it is complete.

    Parameters
    ----------
    azimuth_samples : int or None
        Azimuths per revolution; None takes the row count of the first message given to
        :meth:`add_message` (for messages that each hold a revolution).
    encoder_size : int
        Encoder counts per revolution.
    max_missing : int
        A revolution with more azimuths absent is dropped and counted.
    strict : bool
        Strict or tolerant assembly (see the module docstring).
    where : callable, optional
        ``where(message, row)`` names a message (and a row of it, or None) in errors.
    fields : RowFields
        The field names errors give.
    on_error : callable, optional
        Given, a bad message's :class:`radarmap.DataError` is passed to it instead of raised,
        the rest of that message is ignored and the revolution it falls in is dropped
        uncounted (only :meth:`add_message` does this).

    Attributes
    ----------
    tally : RevolutionTally
        What was not passed on.
    """

    def __init__(self, azimuth_samples: int | None, encoder_size: int, *, max_missing: int = 0,
                 strict: bool = False, where: Callable[[int | None, int | None], str] = _where,
                 fields: RowFields = RowFields(), on_error: Callable[[DataError], None] | None = None) -> None:
        self.azimuth_samples = azimuth_samples
        self.encoder_size = encoder_size
        self.max_missing = max_missing
        self.strict = strict
        self.where = where
        self.fields = fields
        self.on_error = on_error
        self.tally = RevolutionTally(azimuth_samples=azimuth_samples)
        self._building: _Building | None = None
        self._previous_encoder: int | None = None
        self._at_boundary = False          # the next revolution begins at a boundary
        self._closed_on_last = False       # the last row closed a revolution on its last azimuth
        self._bins: tuple[int, np.dtype, int | None] | None = None   # n_bins, dtype, first message

    def add(self, encoder: int, timestamp_us: int, counts: np.ndarray, *, message: int | None = None,
            row: int | None = None) -> Revolution | None:
        """Add one row; return the revolution it completes, or None.

        Parameters
        ----------
        encoder : int
            Encoder count of the row, 0 to ``encoder_size - 1``.
        timestamp_us : int
            UNIX time of the row, microseconds.
        counts : ndarray of uint8 or uint16, shape (n_bins,)
            The row's bins.
        message, row : int or None
            Where the row came from, for errors and :attr:`Revolution.first_message`.

        Returns
        -------
        Revolution or None

        Raises
        ------
        DataError
            If the encoder count is out of range or the bins differ from the first row's; in
            strict mode also if the index is filled already or the time goes back.
        """
        if self.azimuth_samples is None:
            raise ValueError("azimuth_samples: unknown until a message gives it (use add_message)")
        self._check_bins(counts.shape[0], counts.dtype, message)
        if not 0 <= encoder < self.encoder_size:
            raise DataError(f"{self.where(message, row)}: {self.fields.encoder}: encoder count {encoder} is not "
                            f"below the encoder size {self.encoder_size}")
        finished = None
        if self._building is not None and self._previous_encoder is not None and encoder < self._previous_encoder:
            finished = self._close(at_boundary=True)
            self._at_boundary = True
        index = encoder * self.azimuth_samples // self.encoder_size
        if self._closed_on_last and self._building is None and index == self.azimuth_samples - 1 > 0:
            # a second row on the last azimuth of the revolution just closed (encoder jitter),
            # not a revolution of its own
            self.tally.duplicate_rows += 1
            return None
        self._closed_on_last = False
        if self._building is None:
            self._building = self._begin(counts.shape[0], counts.dtype, message)
        building = self._building
        if building.filled[index]:
            if self.strict:
                raise DataError(f"{self.where(message, row)}: {self.fields.encoder}: encoder count {encoder} falls "
                                f"on azimuth {index}, already filled by encoder count {building.encoders[index]} "
                                f"(message {building.source_message[index]}); expected one row per azimuth "
                                f"({self.azimuth_samples} azimuths of {self.encoder_size} counts)")
            self.tally.duplicate_rows += 1
        else:
            if self.strict and timestamp_us < building.last_time_us:
                raise DataError(f"{self.where(message, row)}: {self.fields.time}: time {timestamp_us} µs is "
                                f"earlier than the previous azimuth's ({building.last_time_us} µs) within one "
                                "revolution")
            building.counts[index] = counts
            building.encoders[index] = encoder
            building.timestamps_us[index] = timestamp_us
            building.filled[index] = True
            building.source_message[index] = -1 if message is None else message
            building.last_message, building.last_time_us = message, timestamp_us
        self._previous_encoder = encoder
        if not self.strict and index == self.azimuth_samples - 1:
            last = self._close(at_boundary=True)
            self._previous_encoder, self._at_boundary, self._closed_on_last = None, True, True
            # one row can end two revolutions (a wrap onto the last index); the first is passed on
            return last if finished is None else finished
        return finished

    def add_message(self, message: int, encoders: np.ndarray, timestamps_us: np.ndarray, counts: np.ndarray,
                    valid: np.ndarray | None = None) -> Iterator[Revolution]:
        """Add the rows of one message; yield the revolutions they complete.

        Parameters
        ----------
        message : int
            The message's index on its topic.
        encoders : ndarray of int, shape (n_rows,)
        timestamps_us : ndarray of int, shape (n_rows,)
            UNIX microseconds.
        counts : ndarray of uint8 or uint16, shape (n_rows, n_bins)
        valid : ndarray of bool, shape (n_rows,), optional
            False for rows the recorder marks as not measured (they count as missing).

        Yields
        ------
        Revolution

        Raises
        ------
        DataError
            As :meth:`add` does, unless ``on_error`` was given.
        """
        n_rows, n_bins = counts.shape
        if self.azimuth_samples is None:
            self.azimuth_samples = self.tally.azimuth_samples = n_rows
        try:
            self._check_bins(n_bins, counts.dtype, message)
        except DataError as error:
            self._reject(error)
            return
        rows = range(n_rows) if valid is None else np.flatnonzero(valid)
        for row in rows:
            try:
                revolution = self.add(int(encoders[row]), int(timestamps_us[row]), counts[row], message=message,
                                      row=int(row) if n_rows > 1 else None)
            except DataError as error:
                self._reject(error)
                return
            if revolution is not None:
                yield revolution

    def finish(self) -> Revolution | None:
        """End of the data: return the revolution in progress if it may be passed on."""
        if self._building is None:
            return None
        return self._close(at_boundary=False)

    def abandon(self, *, counted: bool = True) -> None:
        """Drop the revolution in progress (the stream broke); count it if it had rows and
        ``counted`` (not when the consumer stopped the stream)."""
        building, self._building = self._building, None
        if building is not None and not building.spoiled and counted:
            self.tally.partial_revolutions += 1
        self._previous_encoder, self._at_boundary, self._closed_on_last = None, False, False

    def reconfigure(self, azimuth_samples: int, encoder_size: int) -> None:
        """Abandon the revolution in progress and assemble another geometry from now on."""
        self.abandon()
        self.azimuth_samples = self.tally.azimuth_samples = azimuth_samples
        self.encoder_size = encoder_size
        self._bins = None

    def _check_bins(self, n_bins: int, dtype: np.dtype, message: int | None) -> None:
        if self._bins is None:
            self._bins = (n_bins, dtype, message)
        elif (n_bins, dtype) != self._bins[:2]:
            first = "the first row" if self._bins[2] is None else f"message {self._bins[2]}"
            raise DataError(f"{self.where(message, None)}: {self.fields.bins}: has {n_bins} bins of {dtype}, "
                            f"expected {self._bins[0]} of {self._bins[1]} like {first}")

    def _reject(self, error: DataError) -> None:
        if self.on_error is None:
            raise error
        self.on_error(error)
        if self._building is not None:
            self._building.spoiled = True

    def _begin(self, n_bins: int, dtype: np.dtype, message: int | None) -> _Building:
        n = self.azimuth_samples
        return _Building(np.zeros((n, n_bins), dtype=dtype), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64),
                         np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64), message, bounded=self._at_boundary)

    def _close(self, *, at_boundary: bool) -> Revolution | None:
        building, self._building = self._building, None
        if building.spoiled:
            return None
        missing = int(np.count_nonzero(~building.filled))
        tally = self.tally
        if missing <= self.max_missing:
            tally.azimuths_missing += missing
            if missing:
                keep = building.filled
                return Revolution(np.flatnonzero(keep), building.encoders[keep], building.timestamps_us[keep],
                                  building.counts[keep], missing, building.first_message, building.last_message)
            return Revolution(np.arange(building.filled.size), building.encoders, building.timestamps_us,
                              building.counts, 0, building.first_message, building.last_message)
        if building.bounded and at_boundary:
            tally.revolutions_dropped += 1
            tally.azimuths_missing_dropped += missing
            if tally.first_dropped is None:
                tally.first_dropped = (building.first_message, building.last_message)
        else:
            tally.partial_revolutions += 1
        return None
