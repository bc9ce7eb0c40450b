"""What a Navtech sensor's counts mean: the power scale of its bins and its encoder's counts per turn.

Every source of Navtech data (``oxford``, ``boreas``, ``radiate``, ``navtech``, ``rosbag``)
takes these as parameters. Their ``Params`` inherit the mixins below, beside
:class:`radarmap.SourceParams`, so that the names, defaults and checks are written once:

- :class:`NavtechCounts`: ``db_per_count``, the scale of 8-bit bins (every source);
- :class:`HighPrecisionCounts`: adds ``db_per_count_16bit``, the scale of 16-bit bins (the
  live radar and ROS bags, which may carry them);
- :class:`EncoderCounts`: adds ``encoder_size``, the encoder counts per revolution (where it
  is not read from the data).

A mixin goes before ``SourceParams`` among the bases (``class Params(EncoderCounts,
SourceParams)``); its ``__post_init__`` checks its fields after ``SourceParams``' own.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from radarmap import DataError, check_range
from radarmap.formats import oxford

#: The largest power in dB a bin may have: float64 holds 3082 dB, and a detector's window sums
#: up to 10^4 such values (40 dB more).
_MAX_DB = 10.0 * math.log10(sys.float_info.max) - 40.0


@dataclass(frozen=True, kw_only=True)
class NavtechCounts:
    """The power scale of 8-bit bins.

    Attributes
    ----------
    db_per_count : float
        Scale of the 8-bit power values, dB per count, in (0, 2].
    """

    db_per_count: float = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("db_per_count", self.db_per_count, low=0.0, high=2.0, low_open=True)


@dataclass(frozen=True, kw_only=True)
class HighPrecisionCounts(NavtechCounts):
    """The power scales of 8-bit and 16-bit bins.

    The scale of 16-bit bins is not documented by Navtech (navtech-protocol.md 12.3): the
    default, 1/256 of 0.5 dB, takes them as the 8-bit scale with eight more fractional bits.

    Attributes
    ----------
    db_per_count_16bit : float
        Scale of the 16-bit power values, dB per count, in (0, ``db_per_count_16bit_max``].
    """

    #: The largest ``db_per_count_16bit`` a source accepts.
    db_per_count_16bit_max: ClassVar[float] = 2.0

    db_per_count_16bit: float = 0.5 / 256

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("db_per_count_16bit", self.db_per_count_16bit, low=0.0, high=self.db_per_count_16bit_max,
                    low_open=True)


@dataclass(frozen=True, kw_only=True)
class EncoderCounts(NavtechCounts):
    """The power scale of 8-bit bins and the encoder's counts per revolution.

    Attributes
    ----------
    encoder_size : int or None
        Encoder counts per revolution, 1 to 65536 (Oxford and Boreas: 5600). A source whose
        data may state it redeclares the field as ``int | None = None`` (None: the data's).
    """

    encoder_size: int = oxford.ENCODER_SIZE

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.encoder_size is not None:
            check_range("encoder_size", self.encoder_size, low=1, high=65536)


def counts_to_power(counts: np.ndarray, db_per_count: float, db_per_count_16bit: float) -> np.ndarray:
    """Sensor counts to linear power, ``10 ** (count * dB per count / 10)``.

    Parameters
    ----------
    counts : ndarray of uint8 or uint16, any shape, e.g. (n_azimuths, n_bins)
        8-bit counts take ``db_per_count``, 16-bit counts ``db_per_count_16bit``.
    db_per_count, db_per_count_16bit : float
        dB per count of each width.

    Returns
    -------
    ndarray of float64, the shape of ``counts``
        Linear power.

    Raises
    ------
    DataError
        A 16-bit count whose power at ``db_per_count_16bit`` is beyond float64's range.
    """
    if counts.dtype == np.uint8:
        return oxford.counts_to_power(counts, db_per_count)
    top = int(counts.max()) if counts.size else 0
    if top * db_per_count_16bit >= _MAX_DB:
        raise DataError(f"a 16-bit count of {top} at db_per_count_16bit {db_per_count_16bit:g} is "
                        f"{top * db_per_count_16bit:.0f} dB, beyond the {_MAX_DB:.0f} dB whose sums float64 "
                        f"holds: is the scale of 16-bit bins smaller? (the default, "
                        f"{HighPrecisionCounts.db_per_count_16bit:g}, is the 8-bit scale with eight more "
                        "fractional bits)")
    return 10.0 ** (counts * db_per_count_16bit / 10.0)
