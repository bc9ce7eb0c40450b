"""Decoders of each message type the ``rosbag`` source reads: azimuth rows and configurations.

Each decoder takes a deserialised message and returns plain arrays (:class:`AzimuthRows`) or
the scan geometry a configuration states (:class:`Geometry`); a field that cannot be decoded
raises :class:`FieldError`, to which the source adds the bag, topic and message.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from radarmap.formats import oxford
from radarmap_plugins.navtech.codec import float32_decimal

from .messages import IMAGE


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


def _stamp_us(stamp: Any, name: str = "header.stamp", also: str = "") -> int:
    if not 0 <= stamp.nanosec < 1_000_000_000:
        raise FieldError(f"{name}.nanosec", f"is {stamp.nanosec}, expected nanoseconds below 1e9")
    if stamp.sec == 0 and stamp.nanosec == 0:
        # an unset stamp: every azimuth at 1970-01-01, revolutions at one time
        raise FieldError(name, f"is 0{also}: the message has no time")
    return int(stamp.sec) * 1_000_000 + int(stamp.nanosec) // 1000


def _ntp_us(seconds: int, split_ns: int) -> int:
    if not 0 <= split_ns < 1_000_000_000:
        raise FieldError("ntp_split_seconds", f"is {split_ns}, expected nanoseconds below 1e9")
    if seconds == 0:
        raise FieldError("ntp_seconds", "is 0: the message has no time")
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
    stamp = (_ntp_us(msg.ntp_seconds, msg.ntp_split_seconds) if msg.ntp_seconds
             else _stamp_us(msg.header.stamp, also=", and ntp_seconds is 0"))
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
    if not timestamps.any():
        raise FieldError("timestamps", "are all 0: the message has no time")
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
    if not timestamps.any():
        raise FieldError("image", "rows' timestamps are all 0: the message has no time")
    return AzimuthRows(encoder, timestamps, pixels[:, oxford.METADATA_COLUMNS:], meta[:, 10] == oxford.VALID)


def bin_size_to_m(value: float) -> float | None:
    """A configuration's bin size in metres: 1 and above are tenths of millimetres (the TCP
    protocol's unit), below 1 metres; 0 means unset."""
    if not value > 0:
        return None
    return float(value) / 10_000.0 if value >= 1.0 else float(value)


def decode_navtech_configuration(msg: Any) -> Geometry:
    """``navtech_msgs/msg/RadarConfigurationMsg``; ``bin_size`` (a float32, read as the decimal the
    recorder wrote: 0.0438, not 0.043800000101) as :func:`bin_size_to_m`."""
    return Geometry(msg.azimuth_samples or None, msg.encoder_size or None,
                    bin_size_to_m(float32_decimal(msg.bin_size)))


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

