"""The base class for scan sources: the ``max_scans`` limit and the count of scans yielded."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import ClassVar

from .errors import DataError
from .params import SourceParams
from .types import BuildContext, GridSpec, GroundTruth, Scan


class ScanSource:
    """Base class for sources. Subclasses implement :meth:`_scans`.

    Iterating the source yields at most ``params.max_scans`` complete scans and counts them in
    ``n_scans_yielded``; with ``on_bad_scan: skip`` the scans that fail to read are skipped and
    their errors kept in ``skipped_scans``. Subclasses' ``Params`` inherit from
    :class:`radarmap.SourceParams`.
    """

    name: ClassVar[str] = ""
    Params: ClassVar[type] = SourceParams

    def __init__(self, params: SourceParams, *, context: BuildContext) -> None:
        self.params = params
        self.context = context
        self.n_scans_yielded = 0
        self.skipped_scans: list[str] = []

    def _scans(self) -> Iterator[Scan | Callable[[], Scan]]:
        """Yield every scan the source has, in time order: a :class:`Scan`, or a function that
        reads one. A :class:`DataError` raised by such a function concerns that scan alone (and
        ``on_bad_scan: skip`` skips it); one raised by the iterator itself ends the run."""
        raise NotImplementedError

    def _available_scans(self) -> int | None:
        """Number of scans :meth:`_scans` would yield, if known without reading data."""
        return None

    def __iter__(self) -> Iterator[Scan]:
        self.n_scans_yielded = 0
        self.skipped_scans = []
        limit = self.params.max_scans
        skip = self.params.on_bad_scan == "skip"
        scans = self._scans()
        try:
            for item in scans:
                if callable(item):
                    try:
                        item = item()
                    except DataError as exc:
                        if not skip:
                            raise
                        self.skipped_scans.append(str(exc))
                        continue
                self.n_scans_yielded += 1
                yield item
                if limit is not None and self.n_scans_yielded >= limit:
                    return
        finally:
            close = getattr(scans, "close", None)
            if close is not None:
                close()

    @property
    def expected_scans(self) -> int | None:
        """Scans this source will yield, ``max_scans`` applied; None if unknown."""
        available = self._available_scans()
        limit = self.params.max_scans
        if available is None:
            return limit
        return available if limit is None else min(available, limit)

    def ground_truth(self, grid: GridSpec) -> GroundTruth | None:
        """Ground-truth occupancy on ``grid`` in the map frame, where the source knows it."""
        return None

    def describe(self) -> str:
        """One line saying what the source reads."""
        return self.name

    def close(self) -> None:
        """Release files or connections. Called at the end of every run."""
