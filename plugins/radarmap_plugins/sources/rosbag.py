"""The ``rosbag`` source: Navtech radar revolutions from ROS 1 and ROS 2 bags, read with ``rosbags``.

Message types read (navtech-protocol.md section 11):

========================================  ===========================================================
``navtech_msgs/msg/RadarFftDataMsg``      one azimuth, 8-bit bins; time from ``ntp_seconds`` and
                                          ``ntp_split_seconds`` (ns), else the header stamp
``messages/msg/RadarFftDataMessage``      the same as big-endian byte arrays (also published as
                                          ``nav_messages/msg/RadarFftDataMsg``)
``nav_ross/msg/FFTData``                  ROS 1, one azimuth, 8-bit bins; time from the header stamp
``nav_ross/msg/HighPrecisionFFTData``     the same with 16-bit bins
``navtech_msgs/msg/RadarBScanMsg``        one revolution: an image (row = azimuth), ``encoder_values``
                                          and ``timestamps`` (ns) per row
``sensor_msgs/msg/Image``                 one revolution in the Oxford/Boreas row layout (11 metadata
                                          bytes, then 8-bit bins)
========================================  ===========================================================

and the configuration messages ``navtech_msgs/msg/RadarConfigurationMsg``,
``messages/msg/RadarConfigurationMessage`` and ``nav_ross/msg/nav_msg``.

Revolutions are assembled from the azimuth rows in bag order: a new revolution starts where the
encoder count decreases, and each row goes to azimuth index ``encoder * azimuth_samples //
encoder_size`` (the row rule of the Boreas recorder). A revolution is passed on only if every
index is filled. One with missing azimuths that lies between two wraps is dropped and its gaps
are counted in :attr:`RosbagSource.missing_azimuths`; an incomplete first or last revolution
(the recording began or ended mid-turn) is discarded without counting. Image rows whose valid
byte is not 255 count as missing.

Azimuths and poses follow the ``oxford`` source with ``poses: identity``: the encoder turns
clockwise seen from above (radarmap's azimuths are its negation), and every scan sits at the
map origin, since bags carry no odometry trusted here.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Rosbag1Error
from rosbags.rosbag2 import ReaderError as Rosbag2Error
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from radarmap import BuildContext, ConfigError, DataError, Pose2D, Scan, ScanSource, SourceParams, check_range
from radarmap.formats import oxford

from .revolutions import counts_to_power

# The project's own .msg texts, written from the field lists of navtech-protocol.md section 11.
# They are registered only for types whose definitions the bag does not carry.
RADAR_FFT_DATA_MSG = """\
std_msgs/Header header
float64 angle
uint16 azimuth
uint16 sweep_counter
uint32 ntp_seconds
uint32 ntp_split_seconds
uint8[] data
uint16 data_length
"""

RADAR_CONFIGURATION_MSG = """\
std_msgs/Header header
uint16 azimuth_samples
uint16 encoder_size
uint16 azimuth_offset
float32 bin_size
uint16 range_in_bins
uint16 expected_rotation_rate
float32 range_gain
float32 range_offset
"""

RADAR_B_SCAN_MSG = """\
sensor_msgs/Image b_scan_img
uint16[] encoder_values
uint64[] timestamps
"""

RADAR_FFT_DATA_MESSAGE = """\
std_msgs/Header header
uint8[] angle
uint8[] azimuth
uint8[] sweep_counter
uint8[] ntp_seconds
uint8[] ntp_split_seconds
uint8[] data
uint8[] data_length
"""

RADAR_CONFIGURATION_MESSAGE = """\
std_msgs/Header header
uint8[] azimuth_samples
uint8[] encoder_size
uint8[] bin_size
uint8[] range_in_bins
uint8[] expected_rotation_rate
"""

NAV_ROSS_FFT_DATA = """\
std_msgs/Header header
float32 angle
uint16 azimuth
uint16 sweepCounter
uint32 size
uint8[] data
"""

NAV_ROSS_HIGH_PRECISION_FFT_DATA = NAV_ROSS_FFT_DATA.replace("uint8[] data", "uint16[] data")

NAV_ROSS_NAV_MSG = """\
float64 range_resolution
uint16 AzimuthSamples
uint16 EncoderSize
uint16 BinSize
uint16 RangeInBins
uint16 ExpectedRotationRate
"""

#: Message type name to .msg text.
MESSAGE_DEFINITIONS: dict[str, str] = {
    "navtech_msgs/msg/RadarFftDataMsg": RADAR_FFT_DATA_MSG,
    "navtech_msgs/msg/RadarConfigurationMsg": RADAR_CONFIGURATION_MSG,
    "navtech_msgs/msg/RadarBScanMsg": RADAR_B_SCAN_MSG,
    "messages/msg/RadarFftDataMessage": RADAR_FFT_DATA_MESSAGE,
    "nav_messages/msg/RadarFftDataMsg": RADAR_FFT_DATA_MESSAGE,
    "messages/msg/RadarConfigurationMessage": RADAR_CONFIGURATION_MESSAGE,
    "nav_ross/msg/FFTData": NAV_ROSS_FFT_DATA,
    "nav_ross/msg/HighPrecisionFFTData": NAV_ROSS_HIGH_PRECISION_FFT_DATA,
    "nav_ross/msg/nav_msg": NAV_ROSS_NAV_MSG,
}

IMAGE = "sensor_msgs/msg/Image"
_BAG_ERRORS = (AnyReaderError, Rosbag1Error, Rosbag2Error, SerdeError, TypesysError, sqlite3.DatabaseError,
               OSError)


def message_typestore(*, ros2: bool) -> Typestore:
    """A fresh typestore of ROS 2 Humble or ROS 1 Noetic with :data:`MESSAGE_DEFINITIONS` registered."""
    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    types: dict[str, Any] = {}
    for name, text in MESSAGE_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


class FieldError(ValueError):
    """A message field that cannot be decoded; the source adds the bag, topic and message."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass(frozen=True)
class AzimuthRows:
    """Azimuth records decoded from one message, in the message's order.

    Attributes
    ----------
    encoder : ndarray of int64, shape (n,)
        Encoder count of each azimuth.
    timestamps_us : ndarray of int64, shape (n,)
        UNIX time of each azimuth in microseconds.
    counts : ndarray of uint8 or uint16, shape (n, n_bins)
        Power on the sensor's logarithmic scale.
    valid : ndarray of bool, shape (n,)
        False for rows the recorder marks as not measured.
    """

    encoder: np.ndarray
    timestamps_us: np.ndarray
    counts: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class Geometry:
    """What a configuration message says about the scan geometry (None: not stated).

    Attributes
    ----------
    azimuth_samples : int or None
        Azimuths per revolution.
    encoder_size : int or None
        Encoder counts per revolution.
    resolution_m : float or None
        Range bin size.
    """

    azimuth_samples: int | None = None
    encoder_size: int | None = None
    resolution_m: float | None = None


def _stamp_us(stamp: Any, name: str = "header.stamp") -> int:
    if not 0 <= stamp.nanosec < 1_000_000_000:
        raise FieldError(f"{name}.nanosec", f"is {stamp.nanosec}, expected nanoseconds below 1e9")
    return int(stamp.sec) * 1_000_000 + int(stamp.nanosec) // 1000


def _ntp_us(seconds: int, split_ns: int) -> int:
    if not 0 <= split_ns < 1_000_000_000:
        raise FieldError("ntp_split_seconds", f"is {split_ns}, expected nanoseconds below 1e9")
    return int(seconds) * 1_000_000 + int(split_ns) // 1000


def _bins(values: Any, name: str, dtypes: tuple[type, ...]) -> np.ndarray:
    bins = np.asarray(values)
    if bins.ndim != 1 or bins.dtype not in dtypes or bins.size == 0:
        expected = " or ".join(f"{np.dtype(d).name}[]" for d in dtypes)
        raise FieldError(name, f"holds {bins.size} values of {bins.dtype}, expected a non-empty {expected}")
    return bins


def _big_endian(values: Any, name: str, size: int) -> int:
    raw = np.asarray(values, dtype=np.uint8).tobytes()
    if len(raw) != size:
        raise FieldError(name, f"holds {len(raw)} bytes, expected {size} (a big-endian uint{8 * size})")
    return int.from_bytes(raw, "big")


def _one_azimuth(encoder: int, timestamp_us: int, bins: np.ndarray) -> AzimuthRows:
    return AzimuthRows(np.array([encoder], dtype=np.int64), np.array([timestamp_us], dtype=np.int64),
                       bins[np.newaxis, :], np.ones(1, dtype=bool))


def decode_navtech_fft(msg: Any) -> AzimuthRows:
    """``navtech_msgs/msg/RadarFftDataMsg``; a zero ``ntp_seconds`` falls back to the header stamp."""
    bins = _bins(msg.data, "data", (np.uint8,))
    if msg.data_length != bins.size:
        raise FieldError("data_length", f"is {msg.data_length}, but data holds {bins.size} bins")
    stamp = _ntp_us(msg.ntp_seconds, msg.ntp_split_seconds) if msg.ntp_seconds else _stamp_us(msg.header.stamp)
    return _one_azimuth(msg.azimuth, stamp, bins)


def decode_byte_array_fft(msg: Any) -> AzimuthRows:
    """``messages/msg/RadarFftDataMessage``: every field a big-endian byte array; ``angle`` is ignored."""
    bins = _bins(msg.data, "data", (np.uint8,))
    length = _big_endian(msg.data_length, "data_length", 2)
    if length != bins.size:
        raise FieldError("data_length", f"is {length}, but data holds {bins.size} bins")
    stamp = _ntp_us(_big_endian(msg.ntp_seconds, "ntp_seconds", 4),
                    _big_endian(msg.ntp_split_seconds, "ntp_split_seconds", 4))
    return _one_azimuth(_big_endian(msg.azimuth, "azimuth", 2), stamp, bins)


def decode_nav_ross_fft(msg: Any) -> AzimuthRows:
    """``nav_ross/msg/FFTData`` and ``HighPrecisionFFTData``; ``size`` (the payload bytes) is ignored."""
    bins = _bins(msg.data, "data", (np.uint8, np.uint16))
    return _one_azimuth(msg.azimuth, _stamp_us(msg.header.stamp), bins)


_PIXEL_TYPES = {"mono8": np.uint8, "8UC1": np.uint8, "mono16": np.uint16, "16UC1": np.uint16}


def image_pixels(image: Any, name: str, encodings: Iterable[str] = tuple(_PIXEL_TYPES)) -> np.ndarray:
    """The pixels of a single-channel ``sensor_msgs/Image``, shape (height, width)."""
    encodings = tuple(encodings)
    if image.encoding not in encodings:
        raise FieldError(f"{name}.encoding", f"is {image.encoding!r}, expected one of {', '.join(encodings)}")
    dtype = np.dtype(_PIXEL_TYPES[image.encoding]).newbyteorder(">" if image.is_bigendian else "<")
    data = np.asarray(image.data, dtype=np.uint8)
    if image.height < 1 or image.width < 1 or image.step < image.width * dtype.itemsize:
        raise FieldError(name, f"is {image.height} x {image.width} pixels with step {image.step}; expected a "
                               f"non-empty image of at least {dtype.itemsize} bytes per pixel")
    if data.size < image.height * image.step:
        raise FieldError(f"{name}.data", f"holds {data.size} bytes, expected height x step = "
                                         f"{image.height * image.step}")
    rows = data[: image.height * image.step].reshape(image.height, image.step)[:, : image.width * dtype.itemsize]
    return np.ascontiguousarray(rows).view(dtype).astype(dtype.newbyteorder("="))


def decode_b_scan(msg: Any) -> AzimuthRows:
    """``navtech_msgs/msg/RadarBScanMsg``: one row per azimuth, ``timestamps`` in nanoseconds."""
    counts = image_pixels(msg.b_scan_img, "b_scan_img")
    encoder = np.asarray(msg.encoder_values, dtype=np.int64)
    timestamps = np.asarray(msg.timestamps, dtype=np.uint64)
    for name, values in (("encoder_values", encoder), ("timestamps", timestamps)):
        if values.shape != (counts.shape[0],):
            raise FieldError(name, f"holds {values.size} values, expected one per image row ({counts.shape[0]})")
    return AzimuthRows(encoder, (timestamps // 1000).astype(np.int64), counts, np.ones(counts.shape[0], dtype=bool))


def decode_polar_image(msg: Any) -> AzimuthRows:
    """``sensor_msgs/Image`` in the Oxford/Boreas row layout (navtech-protocol.md section 10.2)."""
    pixels = image_pixels(msg, "image", ("mono8", "8UC1"))
    if pixels.shape[1] <= oxford.METADATA_COLUMNS:
        raise FieldError("width", f"is {pixels.shape[1]}, expected {oxford.METADATA_COLUMNS} metadata columns and "
                                  "range bins (the Oxford/Boreas layout; images without metadata are not read)")
    meta = pixels[:, : oxford.METADATA_COLUMNS].copy()
    timestamps = meta[:, 0:8].view("<i8")[:, 0].astype(np.int64)
    encoder = meta[:, 8:10].view("<u2")[:, 0].astype(np.int64)
    return AzimuthRows(encoder, timestamps, pixels[:, oxford.METADATA_COLUMNS:], meta[:, 10] == oxford.VALID)


def bin_size_to_m(value: float) -> float | None:
    """A configuration's bin size in metres: 1 and above are tenths of millimetres (the TCP
    protocol's unit), below 1 metres; 0 means unset."""
    if not value > 0:
        return None
    return float(value) / 10_000.0 if value >= 1.0 else float(value)


def decode_navtech_configuration(msg: Any) -> Geometry:
    """``navtech_msgs/msg/RadarConfigurationMsg``; ``bin_size`` as :func:`bin_size_to_m`."""
    # the float32's shortest decimal is the value the recorder wrote (0.0438, not 0.043800000101)
    bin_size = float(str(np.float32(msg.bin_size)))
    return Geometry(msg.azimuth_samples or None, msg.encoder_size or None, bin_size_to_m(bin_size))


def decode_byte_array_configuration(msg: Any) -> Geometry:
    """``messages/msg/RadarConfigurationMessage``: big-endian uint16s; ``bin_size`` the 8 little-endian
    bytes of a float64."""
    raw = np.asarray(msg.bin_size, dtype=np.uint8)
    if raw.size != 8:
        raise FieldError("bin_size", f"holds {raw.size} bytes, expected 8 (a little-endian float64)")
    return Geometry(_big_endian(msg.azimuth_samples, "azimuth_samples", 2) or None,
                    _big_endian(msg.encoder_size, "encoder_size", 2) or None,
                    bin_size_to_m(float(raw.view("<f8")[0])))


def decode_nav_msg(msg: Any) -> Geometry:
    """ROS 1 ``nav_ross/msg/nav_msg``: ``range_resolution`` in metres, else ``BinSize``."""
    resolution = float(msg.range_resolution) if msg.range_resolution > 0 else bin_size_to_m(msg.BinSize)
    return Geometry(msg.AzimuthSamples or None, msg.EncoderSize or None, resolution)


@dataclass(frozen=True)
class DataFormat:
    """How one message type carries azimuths, and its field names for messages."""

    decode: Callable[[Any], AzimuthRows]
    encoder_field: str
    time_field: str
    bins_field: str
    whole_revolutions: bool = False


@dataclass(frozen=True)
class ConfigurationFormat:
    """How one configuration type states the geometry; ``fields`` maps :class:`Geometry` names to its own."""

    decode: Callable[[Any], Geometry]
    fields: dict[str, str]


_NAVTECH_FFT_FIELDS = ("azimuth", "ntp_seconds/ntp_split_seconds", "data")
DATA_FORMATS: dict[str, DataFormat] = {
    "navtech_msgs/msg/RadarFftDataMsg": DataFormat(decode_navtech_fft, *_NAVTECH_FFT_FIELDS),
    "messages/msg/RadarFftDataMessage": DataFormat(decode_byte_array_fft, *_NAVTECH_FFT_FIELDS),
    "nav_messages/msg/RadarFftDataMsg": DataFormat(decode_byte_array_fft, *_NAVTECH_FFT_FIELDS),
    "nav_ross/msg/FFTData": DataFormat(decode_nav_ross_fft, "azimuth", "header.stamp", "data"),
    "nav_ross/msg/HighPrecisionFFTData": DataFormat(decode_nav_ross_fft, "azimuth", "header.stamp", "data"),
    "navtech_msgs/msg/RadarBScanMsg": DataFormat(decode_b_scan, "encoder_values", "timestamps", "b_scan_img",
                                                 whole_revolutions=True),
    IMAGE: DataFormat(decode_polar_image, "data (bytes 8-9)", "data (bytes 0-7)", "width", whole_revolutions=True),
}

_SNAKE_FIELDS = {"azimuth_samples": "azimuth_samples", "encoder_size": "encoder_size", "resolution_m": "bin_size"}
CONFIGURATION_FORMATS: dict[str, ConfigurationFormat] = {
    "navtech_msgs/msg/RadarConfigurationMsg": ConfigurationFormat(decode_navtech_configuration, _SNAKE_FIELDS),
    "messages/msg/RadarConfigurationMessage": ConfigurationFormat(decode_byte_array_configuration, _SNAKE_FIELDS),
    "nav_ross/msg/nav_msg": ConfigurationFormat(decode_nav_msg, {"azimuth_samples": "AzimuthSamples",
                                                                 "encoder_size": "EncoderSize",
                                                                 "resolution_m": "range_resolution"}),
}


@dataclass(frozen=True)
class Revolution:
    """One complete revolution, rows in azimuth-index order.

    Attributes
    ----------
    counts : ndarray of uint8 or uint16, shape (azimuth_samples, n_bins)
    encoder : ndarray of int64, shape (azimuth_samples,)
    timestamps_us : ndarray of int64, shape (azimuth_samples,)
    first_message, last_message : int
        Indices, on the topic, of the messages that began and ended it.
    """

    counts: np.ndarray
    encoder: np.ndarray
    timestamps_us: np.ndarray
    first_message: int
    last_message: int


@dataclass
class RevolutionTally:
    """What :func:`assemble_revolutions` did not pass on.

    Attributes
    ----------
    missing_azimuths : int
        Azimuth indices absent from the dropped revolutions.
    dropped_revolutions : int
        Revolutions between two wraps with missing azimuths.
    discarded_partial : int
        Incomplete first and last revolutions (the recording began or ended mid-turn).
    first_dropped : tuple of int or None
        First and last message of the first dropped revolution.
    azimuth_samples : int or None
        The azimuths per revolution the assembly used.
    """

    missing_azimuths: int = 0
    dropped_revolutions: int = 0
    discarded_partial: int = 0
    first_dropped: tuple[int, int] | None = None
    azimuth_samples: int | None = None


@dataclass
class _Building:
    counts: np.ndarray
    encoder: np.ndarray
    timestamps_us: np.ndarray
    filled: np.ndarray
    source_message: np.ndarray
    first_message: int
    last_message: int = -1
    last_time_us: int = -(2**63)
    spoiled: bool = False                # a bad message fell into it (on_bad_scan: skip)


def assemble_revolutions(batches: Iterable[tuple[int, AzimuthRows]], *, azimuth_samples: int | None,
                         encoder_size: int, data_format: DataFormat, where: Callable[[int, int | None], str],
                         tally: RevolutionTally,
                         skip_bad: Callable[[DataError], None] | None = None) -> Iterator[Revolution]:
    """Assemble azimuth rows into complete revolutions (navtech-protocol.md 8.1, step 6).

    Parameters
    ----------
    batches : iterable of (int, AzimuthRows)
        Each message's index on its topic and its rows, in bag order.
    azimuth_samples : int or None
        Azimuths per revolution; None takes the row count of the first message (for messages
        that each hold a revolution).
    encoder_size : int
        Encoder counts per revolution.
    data_format : DataFormat
        The message type, for its field names.
    where : callable
        ``where(message_index, row)`` names a message (and a row, or None) for errors.
    tally : RevolutionTally
        Updated with what is dropped.
    skip_bad : callable or None
        Given, a bad message is passed to it instead of raised, and the revolution it falls in
        is dropped; the rest of the message is ignored.

    Yields
    ------
    Revolution

    Raises
    ------
    DataError
        If the bin count changes, an encoder count reaches ``encoder_size``, two rows fall on
        one azimuth index, or timestamps decrease within a revolution.
    """
    shape: tuple[int, np.dtype, int] | None = None
    building: _Building | None = None
    previous_encoder = -1
    bounded_before = False

    def close(bounded_after: bool) -> Revolution | None:
        assert building is not None
        if building.spoiled:
            return None
        missing = int(np.count_nonzero(~building.filled))
        if missing == 0:
            return Revolution(building.counts, building.encoder, building.timestamps_us,
                              building.first_message, building.last_message)
        if bounded_before and bounded_after:
            tally.missing_azimuths += missing
            tally.dropped_revolutions += 1
            if tally.first_dropped is None:
                tally.first_dropped = (building.first_message, building.last_message)
        else:
            tally.discarded_partial += 1
        return None

    def bad(error: DataError) -> None:
        if skip_bad is None:
            raise error
        skip_bad(error)
        if building is not None:
            building.spoiled = True

    for message, rows in batches:
        n_rows, n_bins = rows.counts.shape
        if shape is None:
            azimuth_samples = tally.azimuth_samples = azimuth_samples or n_rows
            shape = (n_bins, rows.counts.dtype, message)
        elif (n_bins, rows.counts.dtype) != shape[:2]:
            bad(DataError(f"{where(message, None)}: {data_format.bins_field}: has {n_bins} bins of "
                          f"{rows.counts.dtype}, expected {shape[0]} of {shape[1]} like message {shape[2]}"))
            continue
        for row in np.flatnonzero(rows.valid):
            encoder = int(rows.encoder[row])
            timestamp = int(rows.timestamps_us[row])
            label = where(message, int(row) if n_rows > 1 else None)
            if not 0 <= encoder < encoder_size:
                bad(DataError(f"{label}: {data_format.encoder_field}: encoder count {encoder} is not below the "
                              f"encoder size {encoder_size}"))
                break
            if building is not None and encoder < previous_encoder:
                if (revolution := close(bounded_after=True)) is not None:
                    yield revolution
                building, bounded_before = None, True
            if building is None:
                building = _Building(np.zeros((azimuth_samples, n_bins), dtype=shape[1]),
                                     np.zeros(azimuth_samples, dtype=np.int64),
                                     np.zeros(azimuth_samples, dtype=np.int64),
                                     np.zeros(azimuth_samples, dtype=bool),
                                     np.zeros(azimuth_samples, dtype=np.int64), message)
            index = encoder * azimuth_samples // encoder_size
            if building.filled[index]:
                bad(DataError(f"{label}: {data_format.encoder_field}: encoder count {encoder} falls on azimuth "
                              f"{index}, already filled by encoder count {building.encoder[index]} (message "
                              f"{building.source_message[index]}); expected one row per azimuth "
                              f"({azimuth_samples} azimuths of {encoder_size} counts)"))
                break
            if timestamp < building.last_time_us:
                bad(DataError(f"{label}: {data_format.time_field}: time {timestamp} µs is earlier than the "
                              f"previous azimuth's ({building.last_time_us} µs) within one revolution"))
                break
            building.counts[index] = rows.counts[row]
            building.encoder[index] = encoder
            building.timestamps_us[index] = timestamp
            building.filled[index] = True
            building.source_message[index] = message
            building.last_message, building.last_time_us = message, timestamp
            previous_encoder = encoder
    if building is not None and (revolution := close(bounded_after=False)) is not None:
        yield revolution


def _listing(topics: dict[str, str | None]) -> str:
    return ", ".join(f"{name} ({msgtype})" for name, msgtype in topics.items()) or "none"


@contextmanager
def _bag_errors(path: Path) -> Iterator[None]:
    try:
        yield
    except _BAG_ERRORS as exc:
        raise DataError(f"{path}: cannot read the bag: {exc} (expected a ROS 1 .bag file, or a ROS 2 bag: a folder "
                        "with metadata.yaml, or its .db3 or .mcap file)") from exc


class RosbagSource(ScanSource):
    """Read Navtech radar revolutions from a ROS 1 ``.bag`` file or a ROS 2 bag.

    The data topic, the configuration topic and the geometry default to what the bag holds;
    see the module docstring for the message types and the revolution rule. The counters of
    dropped azimuths are reset on every iteration and reported by :meth:`report`.
    """

    name: ClassVar[str] = "rosbag"

    @dataclass(frozen=True, kw_only=True)
    class Params(SourceParams):
        """
        Attributes
        ----------
        path : Path
            A ROS 1 ``.bag`` file, or a ROS 2 bag folder (or its ``.db3`` / ``.mcap`` file).
        topic : str or None
            The radar topic; None takes the single topic of a Navtech type, else the single
            ``sensor_msgs/Image`` topic.
        config_topic : str or None
            The configuration topic; None takes the single topic of a configuration type, if any.
        db_per_count : float
            Scale of 8-bit power values.
        db_per_count_16bit : float
            Scale of 16-bit power values; the default (1/256 of 0.5 dB) assumes the 8-bit scale
            with eight more fractional bits (navtech-protocol.md 12.3 leaves it open).
        resolution_m : float or None
            Range bin size; None takes the configuration message's.
        encoder_size : int or None
            Encoder counts per revolution; None takes the configuration message's.
        azimuth_samples : int or None
            Azimuths per revolution; None takes the configuration message's, or for image
            messages the first image's height.
        """

        path: Path
        topic: str | None = None
        config_topic: str | None = None
        db_per_count: float = 0.5
        db_per_count_16bit: float = 0.5 / 256
        resolution_m: float | None = None
        encoder_size: int | None = None
        azimuth_samples: int | None = None

        def __post_init__(self) -> None:
            super().__post_init__()
            check_range("db_per_count", self.db_per_count, low=0.0, high=2.0, low_open=True)
            check_range("db_per_count_16bit", self.db_per_count_16bit, low=0.0, high=2.0 / 256, low_open=True)
            if self.resolution_m is not None:
                check_range("resolution_m", self.resolution_m, low=0.0, low_open=True)
            for name in ("encoder_size", "azimuth_samples"):
                if getattr(self, name) is not None:
                    check_range(name, getattr(self, name), low=1, high=65536)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        super().__init__(params, context=context)
        self.tally = RevolutionTally()
        if not params.path.exists():
            raise ConfigError(f"source.path: {params.path} does not exist; expected a ROS 1 .bag file or a "
                              "ROS 2 bag folder")
        self._typestore = message_typestore(ros2=params.path.suffix != ".bag")
        with self._open() as reader:
            topics = {name: info.msgtype for name, info in reader.topics.items()}
            self.topic = self._choose_topic(topics)
            self.msgtype = topics[self.topic]
            self.config_topic = self._choose_config_topic(topics)
            self._config, self._config_index, self._config_format = Geometry(), None, None
            if self.config_topic is not None:
                self._config_format = CONFIGURATION_FORMATS[topics[self.config_topic]]
                for _, index, msg in self._messages(reader, [self.config_topic]):
                    self._config = self._decode(self._config_format.decode, msg, self.config_topic, index)
                    self._config_index = index
                    break
        self.format = DATA_FORMATS[self.msgtype]
        self.geometry = self._resolve_geometry()

    @property
    def missing_azimuths(self) -> int:
        """Azimuths absent from the revolutions dropped so far."""
        return self.tally.missing_azimuths

    @contextmanager
    def _open(self) -> Iterator[AnyReader]:
        with _bag_errors(self.params.path):
            with AnyReader([self.params.path], default_typestore=self._typestore) as reader:
                yield reader

    def _where(self, topic: str, message: int, row: int | None = None) -> str:
        return f"{self.params.path}: topic {topic!r}, message {message}" + ("" if row is None else f", row {row}")

    def _choose_topic(self, topics: dict[str, str | None]) -> str:
        path, topic = self.params.path, self.params.topic
        if topic is not None:
            if topic not in topics:
                raise ConfigError(f"source.topic: {topic!r} is not in {path}; its topics: {_listing(topics)}")
            if topics[topic] not in DATA_FORMATS:
                raise ConfigError(f"source.topic: {topic!r} in {path} has type {topics[topic]}, which the rosbag "
                                  f"source does not read; it reads {', '.join(DATA_FORMATS)}")
            return topic
        navtech = {t: m for t, m in topics.items() if m in DATA_FORMATS and m != IMAGE}
        candidates = navtech or {t: m for t, m in topics.items() if m == IMAGE}
        if not candidates:
            raise DataError(f"{path}: no topic of a type the rosbag source reads ({', '.join(DATA_FORMATS)}); "
                            f"its topics: {_listing(topics)}")
        if len(candidates) > 1:
            raise DataError(f"{path}: {len(candidates)} topics could hold the radar: {_listing(candidates)}; "
                            "choose one with source.topic")
        return next(iter(candidates))

    def _choose_config_topic(self, topics: dict[str, str | None]) -> str | None:
        path, topic = self.params.path, self.params.config_topic
        if topic is not None:
            if topics.get(topic) not in CONFIGURATION_FORMATS:
                found = f"has type {topics[topic]}" if topic in topics else "is not in the bag"
                raise ConfigError(f"source.config_topic: {topic!r} {found} ({path}); expected one of "
                                  f"{', '.join(CONFIGURATION_FORMATS)}; its topics: {_listing(topics)}")
            return topic
        candidates = {t: m for t, m in topics.items() if m in CONFIGURATION_FORMATS}
        if len(candidates) > 1:
            raise DataError(f"{path}: {len(candidates)} configuration topics: {_listing(candidates)}; choose one "
                            "with source.config_topic")
        return next(iter(candidates), None)

    def _messages(self, reader: AnyReader, topics: list[str]) -> Iterator[tuple[str, int, Any]]:
        """Deserialised messages of ``topics`` in bag order, with each one's topic and index on it."""
        connections = [c for c in reader.connections if c.topic in topics]
        deserializers = {}
        for msgtype in {c.msgtype for c in connections}:
            if msgtype in reader.typestore.fielddefs:
                deserializers[msgtype] = reader.deserialize
            else:
                deserializers[msgtype] = (self._typestore.deserialize_cdr if reader.is2
                                          else self._typestore.deserialize_ros1)
        counts = dict.fromkeys(topics, 0)
        for connection, _, raw in reader.messages(connections=connections):
            topic, msgtype = connection.topic, connection.msgtype
            index = counts[topic]
            counts[topic] += 1
            try:
                msg = deserializers[msgtype](raw, msgtype)
            except (*_BAG_ERRORS, ValueError, IndexError, KeyError) as exc:
                raise DataError(f"{self._where(topic, index)}: cannot decode a {msgtype}: {exc}") from exc
            yield topic, index, msg

    def _decode(self, decode: Callable[[Any], Any], msg: Any, topic: str, index: int) -> Any:
        try:
            return decode(msg)
        except FieldError as exc:
            raise DataError(f"{self._where(topic, index)}: {exc}") from None
        except AttributeError as exc:
            raise DataError(f"{self._where(topic, index)}: {exc.name}: the bag's definition of {msg.__msgtype__} "
                            "lacks this field") from None

    def _resolve_geometry(self) -> Geometry:
        p, config = self.params, self._config
        found = (f"its configuration message on {self.config_topic!r} does not state it" if self.config_topic
                 else f"it has no configuration topic ({', '.join(CONFIGURATION_FORMATS)})")
        resolved = {}
        for name, what in (("resolution_m", "the range bin size in metres"),
                           ("encoder_size", "the encoder counts per revolution"),
                           ("azimuth_samples", "the azimuths per revolution")):
            resolved[name] = getattr(p, name) if getattr(p, name) is not None else getattr(config, name)
            if resolved[name] is None and not (name == "azimuth_samples" and self.format.whole_revolutions):
                raise ConfigError(f"source.{name}: {p.path} does not give {what} ({found}); set source.{name}")
        if resolved["azimuth_samples"] is not None and resolved["azimuth_samples"] > resolved["encoder_size"]:
            raise ConfigError(f"source.azimuth_samples: {resolved['azimuth_samples']} azimuths per revolution "
                              f"exceed the encoder size {resolved['encoder_size']} ({p.path})")
        return Geometry(**resolved)

    def _check_configuration(self, index: int, config: Geometry) -> None:
        """Refuse a configuration that changes a geometry value taken from the first one."""
        for name, value in vars(config).items():
            first = getattr(self._config, name)
            if getattr(self.params, name) is None and value != first:
                raise DataError(f"{self._where(self.config_topic, index)}: {self._config_format.fields[name]}: gives "
                                f"{name} {value}, but message {self._config_index} gave {first}; configuration "
                                f"changes within a bag are not supported (set source.{name} to override)")

    def _batches(self, reader: AnyReader) -> Iterator[tuple[int, AzimuthRows]]:
        """Every data message's rows, checking the configuration messages between them."""
        topics = [self.topic] + ([self.config_topic] if self.config_topic is not None else [])
        for topic, index, msg in self._messages(reader, topics):
            if topic == self.topic:
                try:
                    rows = self._decode(self.format.decode, msg, topic, index)
                except DataError as error:
                    if self.params.on_bad_scan != "skip":
                        raise
                    self.skipped_scans.append(str(error))   # its revolution then lacks an azimuth
                    continue
                yield index, rows
            else:
                self._check_configuration(index, self._decode(self._config_format.decode, msg, topic, index))

    def _scans(self) -> Iterator[Scan]:
        p, geometry = self.params, self.geometry
        self.tally = RevolutionTally()
        n_yielded = 0
        with self._open() as reader:
            revolutions = assemble_revolutions(
                self._batches(reader), azimuth_samples=geometry.azimuth_samples,
                encoder_size=geometry.encoder_size, data_format=self.format,
                where=lambda message, row: self._where(self.topic, message, row), tally=self.tally,
                skip_bad=(lambda error: self.skipped_scans.append(str(error))) if p.on_bad_scan == "skip" else None)
            for revolution in revolutions:
                yield Scan(
                    power=counts_to_power(revolution.counts, p.db_per_count, p.db_per_count_16bit),
                    azimuths_rad=oxford.encoder_to_azimuth(revolution.encoder, geometry.encoder_size),
                    resolution_m=geometry.resolution_m,
                    timestamp_us=int(revolution.timestamps_us[0]),
                    pose=Pose2D(),
                    azimuth_timestamps_us=revolution.timestamps_us,
                    index=n_yielded,
                    label=f"{p.path} {self.topic} messages {revolution.first_message}-{revolution.last_message}",
                )
                n_yielded += 1
        if n_yielded == 0:
            tally = self.tally
            if tally.first_dropped is not None:
                first, last = tally.first_dropped
                raise DataError(f"{self._where(self.topic, first)}: {self.format.encoder_field}: no complete "
                                f"revolution; {tally.dropped_revolutions} revolutions (the first from message "
                                f"{first} to {last}) lack {tally.missing_azimuths} azimuths in all, of "
                                f"{tally.azimuth_samples} each (is azimuth_samples right?)")
            raise DataError(f"{p.path}: topic {self.topic!r} holds no complete revolution (the first and last "
                            "revolutions of a recording are discarded when incomplete)")

    def describe(self) -> str:
        return f"rosbag: {self.params.path} topic {self.topic} ({self.msgtype})"

    def report(self) -> dict[str, object]:
        """The topics and geometry used, and what the revolution assembly dropped."""
        return {"topic": self.topic, "msgtype": self.msgtype, "config_topic": self.config_topic,
                **vars(self.geometry), "azimuth_samples": self.tally.azimuth_samples or self.geometry.azimuth_samples,
                "missing_azimuths": self.tally.missing_azimuths,
                "dropped_revolutions": self.tally.dropped_revolutions,
                "discarded_partial_revolutions": self.tally.discarded_partial}
