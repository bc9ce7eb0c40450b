"""The wire codec of Navtech's Colossus TCP protocol: framing, configuration and FFT rows.

Pure byte-level functions, with no sockets: a radar client and a loopback emulator build on
them. Layouts and the choices between disagreeing sources are those of
``docs/navtech-protocol.md`` (section numbers below refer to it):

* every message is a 22-byte header (16-byte signature, ``u8`` version, ``u8`` type, ``u32``
  big-endian payload length) and its payload (§3);
* a configuration (type 10) is a 20-byte big-endian fixed part and a protobuf
  ``ConfigurationData`` blob, of which fields 9 (data width) and 10 (exact bin size in metres)
  are decoded here by hand (§5);
* an FFT row (type 30, 8-bit bins; type 31, 16-bit bins) is a 14-byte fixed part whose two
  timestamp words are little-endian, and the bins from ``fft_data_offset`` on (§6).

Malformed input raises :class:`ProtocolError`, whose message names the byte offset, what was
expected and what was found. Values that cannot be encoded raise :class:`ValueError`.

A bin size travels as a float32, here and in recordings of these radars;
:func:`float32_decimal` recovers the decimal it was written from.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import IntEnum
from numbers import Integral
from typing import NamedTuple

import numpy as np

from radarmap import DataError, ParameterError, check_range

SIGNATURE = bytes.fromhex("00010303 07070f0f 1f1f3f3f 7f7ffefe")
HEADER_SIZE = 22
VERSION = 1
DEFAULT_PORT = 6317
MAX_PAYLOAD_BYTES = 1_048_576
CONFIGURATION_FIXED_SIZE = 20
FFT_DATA_OFFSET = 14

_HEADER_FIELDS = struct.Struct(">BBI")  # version, message type, payload length (§3)
_CONFIGURATION_FIXED = struct.Struct(">6H2f")  # §5.1
_FFT_FIXED = struct.Struct(">3H")  # fft_data_offset, sweep_counter, azimuth (§6.1)
_FFT_TIME_LE = struct.Struct("<2I")  # seconds, split_seconds: little-endian (§6.2)
_FFT_TIME_BE = struct.Struct(">2I")
_NS_PER_S = 1_000_000_000
_U16_MAX = 0xFFFF
_U32_MAX = 0xFFFF_FFFF
_FLOAT32_MAX = float(np.finfo(np.float32).max)
_MAX_BIN_SIZE_M = (_U16_MAX + 0.5) / 1e4  # the largest that rounds to a u16 of tenths of a millimetre
_CONFIGURATION_OFFSETS = {"azimuth_samples": 0, "bin_size_m": 2, "range_in_bins": 4, "encoder_size": 6,
                          "rotation_hz": 8, "packet_rate": 10, "range_gain": 12, "range_offset_m": 16}

# protobuf wire types (field key = number << 3 | wire type)
_VARINT, _FIXED64, _LENGTH_DELIMITED, _FIXED32 = 0, 1, 2, 5
_DATA_WIDTH_FIELD = 9
_RANGE_RESOLUTION_FIELD = 10


class MessageType(IntEnum):
    """Colossus message ids (§4). The parser yields plain ints, since a radar may send others."""

    KEEP_ALIVE = 1
    CONFIGURATION = 10
    CONFIGURATION_REQUEST = 20
    START_FFT_DATA = 21
    STOP_FFT_DATA = 22
    START_HEALTH_MSGS = 23
    STOP_HEALTH_MSGS = 24
    RECALIBRATE_RF_HEALTH = 25
    START_TRACKS = 26
    STOP_TRACKS = 27
    TRANSMIT_ON = 28
    TRANSMIT_OFF = 29
    FFT_DATA = 30
    HIGH_PRECISION_FFT_DATA = 31
    HEALTH = 40
    CONTOUR_UPDATE = 50
    SECTOR_BLANKING_UPDATE = 51
    SYSTEM_RESTART = 76
    LOGGING_LEVELS = 90
    LOGGING_LEVELS_REQUEST = 100
    SET_AUTO_TUNE = 110
    START_NAV_DATA = 120
    STOP_NAV_DATA = 121
    SET_NAV_THRESHOLD = 122
    NAVIGATION_DATA = 123
    SET_NAV_RANGE_OFFSET_AND_GAIN = 124
    START_NON_CONTOUR_FFT_DATA = 140
    SET_NAV_BUFFER_CONFIG = 141
    SET_NAV_BIN_OPERATION = 142
    NAVIGATION_ALARM_DATA = 143
    NAV_AREA_RULES = 144
    NAV_RADAR_RESET = 145
    NAV_RADAR_HALT = 146
    NAVIGATION_CONFIG_REQUEST = 203
    NAVIGATION_CONFIGURATION = 204
    SET_NAVIGATION_CONFIGURATION = 205
    NAV_AREA_RULES_REQUEST = 206
    TIME_SERVER_STATUS_REQUEST = 207
    TIME_SERVER_STATUS = 208


class ProtocolError(DataError):
    """Bytes that break the Colossus protocol.

    Attributes
    ----------
    offset : int
        Where the problem lies: a byte offset into ``where``.
    where : str
        ``"stream"`` (bytes fed to a :class:`MessageParser` since it was made) or the kind of
        payload being decoded.
    """

    def __init__(self, message: str, *, offset: int, where: str) -> None:
        super().__init__(f"{where} byte {offset}: {message}")
        self.offset = offset
        self.where = where


class OversizedMessage(ProtocolError):
    """A header declares a payload longer than the parser's limit."""


class InvalidMessageType(ProtocolError):
    """A header carries message type 0, which no Colossus message uses (§4)."""


class Message(NamedTuple):
    """One framed message, as :class:`MessageParser` yields it."""

    message_type: int
    version: int
    payload: bytes

    def encode(self) -> bytes:
        """The message's bytes on the wire (see :func:`encode_message`)."""
        return encode_message(self.message_type, self.payload, version=self.version)


def encode_message(message_type: int, payload: bytes = b"", *, version: int = VERSION) -> bytes:
    """Frame a payload: the 22-byte header of §3, then the payload.

    Parameters
    ----------
    message_type : int
        1 to 255 (see :class:`MessageType`).
    payload : bytes-like
        At most 2**32 - 1 bytes.
    version : int
        The header's version byte, 0 to 255; radars and the SDK use 1.

    Returns
    -------
    bytes
        ``HEADER_SIZE + len(payload)`` bytes.
    """
    _check_int("message_type", message_type, 1, 0xFF)
    _check_int("version", version, 0, 0xFF)
    payload = bytes(payload)
    if len(payload) > _U32_MAX:
        raise ValueError(f"payload: {len(payload)} bytes do not fit the header's 32-bit length field")
    return SIGNATURE + _HEADER_FIELDS.pack(version, message_type, len(payload)) + payload


@dataclass(frozen=True, slots=True)
class RadarConfiguration:
    """The content of a configuration message (type 10, §5).

    Attributes
    ----------
    azimuth_samples : int
        FFT rows per rotation, 1 to 65535.
    bin_size_m : float
        Range covered by one bin, metres. On the wire twice: in tenths of a millimetre in the
        fixed part, and exactly as a float32 in protobuf field 10 (preferred when present).
    range_in_bins : int
        Bins per row at full range, 0 to 65535.
    encoder_size : int
        Encoder counts per revolution, 1 to 65535.
    rotation_hz : float
        Rotation rate, hertz; sent in millihertz (0 to 65.535 Hz).
    packet_rate : int
        Expected FFT rows per second, 0 to 65535.
    range_gain : float
        Range gain multiplier (float32 on the wire).
    range_offset_m : float
        Range offset, metres (float32 on the wire).
    data_width_bytes : int
        1 (8-bit bins, type 30) or 2 (16-bit bins, type 31): protobuf field 9, 1 when absent.
    other_protobuf_fields : bytes
        The protobuf fields other than 9 and 10, as received (encoded before them).

    Notes
    -----
    Encoding quantises: ``bin_size_m`` to float32 and to 0.1 mm, ``rotation_hz`` to 1 mHz,
    gain and offset to float32.
    """

    azimuth_samples: int
    bin_size_m: float
    range_in_bins: int
    encoder_size: int
    rotation_hz: float
    packet_rate: int
    range_gain: float = 1.0
    range_offset_m: float = 0.0
    data_width_bytes: int = 1
    other_protobuf_fields: bytes = b""

    def __post_init__(self) -> None:
        _check_int("azimuth_samples", self.azimuth_samples, 1, _U16_MAX)
        _check_float("bin_size_m", self.bin_size_m)
        check_range("bin_size_m", self.bin_size_m, low=0.0, low_open=True, high=_MAX_BIN_SIZE_M, high_open=True)
        _check_int("range_in_bins", self.range_in_bins, 0, _U16_MAX)
        _check_int("encoder_size", self.encoder_size, 1, _U16_MAX)
        _check_float("rotation_hz", self.rotation_hz)
        check_range("rotation_hz", self.rotation_hz, low=0.0, high=(_U16_MAX + 0.5) / 1e3, high_open=True)
        _check_int("packet_rate", self.packet_rate, 0, _U16_MAX)
        _check_float("range_gain", self.range_gain)
        _check_float("range_offset_m", self.range_offset_m)
        if self.data_width_bytes not in (1, 2):
            raise ParameterError("data_width_bytes", f"expected 1 or 2, found {self.data_width_bytes!r}")
        if not isinstance(self.other_protobuf_fields, bytes):
            raise ParameterError("other_protobuf_fields", "expected bytes, found "
                                 f"{type(self.other_protobuf_fields).__name__}")
        try:
            numbers = [number for number, *_ in _protobuf_fields(self.other_protobuf_fields, 0, "protobuf")]
        except ProtocolError as exc:
            raise ParameterError("other_protobuf_fields", f"is not a valid protobuf message: {exc}") from None
        if _DATA_WIDTH_FIELD in numbers or _RANGE_RESOLUTION_FIELD in numbers:
            raise ParameterError("other_protobuf_fields", "must not hold fields 9 and 10; they are "
                                 "data_width_bytes and bin_size_m")


def float32_decimal(value: float) -> float:
    """The shortest decimal that a float32 stands for, as a float.

    A radar or recorder that writes a bin size of 0.175 m as a float32 sends
    0.17499999701976776; this returns 0.175 again.

    Parameters
    ----------
    value : float
        A value that went through float32, e.g. a bin size in metres.

    Returns
    -------
    float
        The float nearest to the shortest decimal that rounds to the same float32.
    """
    return float(np.format_float_positional(np.float32(value), unique=True))


def encode_configuration(config: RadarConfiguration) -> bytes:
    """Encode the payload of a configuration message (type 10, §5).

    The protobuf part is ``config.other_protobuf_fields`` followed by field 9 (data width) and
    field 10 (bin size in metres), which are always written.

    Returns
    -------
    bytes
        20 bytes of fixed part, then the protobuf part.
    """
    fixed = _CONFIGURATION_FIXED.pack(
        config.azimuth_samples, round(config.bin_size_m * 1e4), config.range_in_bins, config.encoder_size,
        round(config.rotation_hz * 1e3), config.packet_rate, config.range_gain, config.range_offset_m)
    protobuf = (config.other_protobuf_fields
                + _protobuf_key(_DATA_WIDTH_FIELD, _VARINT) + _encode_varint(config.data_width_bytes)
                + _protobuf_key(_RANGE_RESOLUTION_FIELD, _FIXED32) + struct.pack("<f", config.bin_size_m))
    return fixed + protobuf


def decode_configuration(payload: bytes) -> RadarConfiguration:
    """Decode the payload of a configuration message (type 10, §5).

    An empty or absent protobuf part is accepted: the data width is then 1 and the bin size
    the fixed part's tenths of a millimetre. Unknown protobuf fields are skipped by wire type
    and kept in ``other_protobuf_fields``.

    Raises
    ------
    ProtocolError
        If the payload is shorter than 20 bytes, the protobuf part is malformed (truncated
        varint, length past the end, wire type 3, 4, 6 or 7, field number 0), field 9 is not 1
        or 2, field 10 is not a positive finite float or differs from a nonzero fixed-part bin
        size by 0.1 mm or more, or a fixed field is out of range (e.g. zero azimuth samples).
    """
    where = "configuration payload"
    payload = _fixed_part(payload, CONFIGURATION_FIXED_SIZE, "§5.1", where)
    (azimuth_samples, bin_size_tenth_mm, range_in_bins, encoder_size, rotation_mhz, packet_rate,
     range_gain, range_offset_m) = _CONFIGURATION_FIXED.unpack_from(payload)
    data_width_bytes, bin_size_m, others = 1, bin_size_tenth_mm / 1e4, []
    protobuf = payload[CONFIGURATION_FIXED_SIZE:]
    for number, wire_type, value, start, end in _protobuf_fields(protobuf, CONFIGURATION_FIXED_SIZE, where):
        offset = CONFIGURATION_FIXED_SIZE + start
        if number == _DATA_WIDTH_FIELD:
            _expect_wire_type(number, "datawidth", wire_type, _VARINT, offset, where)
            if value not in (1, 2):
                raise ProtocolError(f"protobuf field 9 (datawidth): expected 1 or 2, found {value}",
                                    offset=offset, where=where)
            data_width_bytes = value
        elif number == _RANGE_RESOLUTION_FIELD:
            _expect_wire_type(number, "rangeresolutionmetres", wire_type, _FIXED32, offset, where)
            (bin_size_m,) = struct.unpack("<f", value)
            if not 0.0 < bin_size_m < _MAX_BIN_SIZE_M:
                raise ProtocolError(f"protobuf field 10 (rangeresolutionmetres): expected a bin size in "
                                    f"(0, {_MAX_BIN_SIZE_M:g}) m, found {bin_size_m!r}", offset=offset, where=where)
            # the fixed part's bin size is the same, quantised to 0.1 mm (§5.1): a float that
            # disagrees was read from the wrong bytes (a message cut short)
            if bin_size_tenth_mm and not abs(bin_size_m * 1e4 - bin_size_tenth_mm) < 1.0 + 1e-6:
                raise ProtocolError(f"protobuf field 10 (rangeresolutionmetres): {bin_size_m!r} m, expected the "
                                    f"fixed part's bin size {bin_size_tenth_mm / 1e4:g} m to within 0.1 mm "
                                    "(a corrupt message?)", offset=offset, where=where)
        else:
            others.append(protobuf[start:end])
    try:
        return RadarConfiguration(azimuth_samples, bin_size_m, range_in_bins, encoder_size, rotation_mhz / 1e3,
                                  packet_rate, range_gain, range_offset_m, data_width_bytes, b"".join(others))
    except ParameterError as exc:
        raise ProtocolError(f"{exc.field}: {exc.message}",
                            offset=_CONFIGURATION_OFFSETS.get(exc.field, 0), where=where) from None


@dataclass(frozen=True, slots=True, eq=False)
class FftRow:
    """The content of one FFT data message (types 30 and 31, §6): one azimuth's bins.

    Attributes
    ----------
    sweep_counter : int
        0 to 65535, one more per message sent (wraps).
    azimuth : int
        Encoder count at which the row was taken, 0 to 65535.
    timestamp_ns : int
        Nanoseconds since the UNIX epoch: ``seconds * 10**9 + split_seconds``; below
        ``2**32 * 10**9`` (seconds are 32-bit).
    bins : ndarray of uint8 or uint16, shape (n_bins,)
        Amplitude per range bin, in sensor counts.

    Notes
    -----
    Two rows are equal when their scalars and bin values are.
    """

    sweep_counter: int
    azimuth: int
    timestamp_ns: int
    bins: np.ndarray

    def __post_init__(self) -> None:
        _check_int("sweep_counter", self.sweep_counter, 0, _U16_MAX)
        _check_int("azimuth", self.azimuth, 0, _U16_MAX)
        _check_int("timestamp_ns", self.timestamp_ns, 0, (_U32_MAX + 1) * _NS_PER_S - 1)
        bins = self.bins
        if not (isinstance(bins, np.ndarray) and bins.ndim == 1 and bins.dtype.kind == "u"
                and bins.dtype.itemsize in (1, 2)):
            found = (f"an array of {bins.dtype} with shape {bins.shape}" if isinstance(bins, np.ndarray)
                     else type(bins).__name__)
            raise ParameterError("bins", f"expected a 1-D array of uint8 or uint16, found {found}")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FftRow):
            return NotImplemented
        return ((self.sweep_counter, self.azimuth, self.timestamp_ns)
                == (other.sweep_counter, other.azimuth, other.timestamp_ns)
                and np.array_equal(self.bins, other.bins))


def encode_fft(row: FftRow, *, high_precision: bool, bins_big_endian: bool = True,
               timestamps_big_endian: bool = False) -> bytes:
    """Encode the payload of an FFT data message (§6.1), with ``fft_data_offset`` 14.

    Parameters
    ----------
    row : FftRow
    high_precision : bool
        True: 16-bit bins (message type 31; uint8 bins are widened). False: 8-bit bins (type 30;
        the bins must be uint8).
    bins_big_endian : bool
        Byte order of 16-bit bins; big-endian by default (§6.1: unconfirmed, so configurable).
    timestamps_big_endian : bool
        Write seconds and split seconds big-endian, as the C# SDK does, instead of the
        little-endian of real radars (§6.2); for testing a client's robustness.

    Returns
    -------
    bytes
        ``14 + n_bins`` bytes (8-bit) or ``14 + 2 * n_bins`` bytes (16-bit).
    """
    seconds, split_ns = divmod(row.timestamp_ns, _NS_PER_S)
    times = _FFT_TIME_BE if timestamps_big_endian else _FFT_TIME_LE
    head = _FFT_FIXED.pack(FFT_DATA_OFFSET, row.sweep_counter, row.azimuth) + times.pack(seconds, split_ns)
    if high_precision:
        return head + row.bins.astype(">u2" if bins_big_endian else "<u2", copy=False).tobytes()
    if row.bins.dtype.itemsize != 1:
        raise ValueError(f"bins: an 8-bit FFT data message (type 30) needs uint8 bins, found {row.bins.dtype}; "
                         "encode with high_precision=True for 16-bit bins (type 31)")
    return head + row.bins.tobytes()


def decode_fft(payload: bytes, *, high_precision: bool, bins_big_endian: bool = True,
               timestamps_big_endian: bool = False) -> FftRow:
    """Decode the payload of an FFT data message (§6.1).

    The bins start at the payload's ``fft_data_offset`` (14 today; larger values are honoured,
    skipping the bytes between).

    Parameters
    ----------
    payload : bytes-like
    high_precision : bool
        True for message type 31 (16-bit bins), False for type 30 (8-bit bins).
    bins_big_endian : bool
        Byte order of 16-bit bins (§6.1); ignored for 8-bit bins.
    timestamps_big_endian : bool
        Read the timestamp words big-endian (only for senders known to do so, §6.2).

    Returns
    -------
    FftRow
        With read-only ``bins`` of uint8 or native uint16, shape (n_bins,).

    Raises
    ------
    ProtocolError
        If the payload is shorter than 14 bytes, ``fft_data_offset`` is below 14 or past the
        end, 16-bit bins take an odd number of bytes, or split seconds are not below 10**9.
    """
    where = f"{'high_precision_' if high_precision else ''}fft_data payload"
    payload = _fixed_part(payload, FFT_DATA_OFFSET, "§6.1", where)
    data_offset, sweep_counter, azimuth = _FFT_FIXED.unpack_from(payload)
    seconds, split_ns = (_FFT_TIME_BE if timestamps_big_endian else _FFT_TIME_LE).unpack_from(payload, 6)
    if not FFT_DATA_OFFSET <= data_offset <= len(payload):
        raise ProtocolError(f"fft_data_offset: expected {FFT_DATA_OFFSET} to {len(payload)} (the fixed part's "
                            f"size to the payload's), found {data_offset}", offset=0, where=where)
    if split_ns >= _NS_PER_S:
        raise ProtocolError(f"split_seconds: expected nanoseconds below 10**9, found {split_ns} (are the "
                            "timestamps in the other byte order? §6.2)", offset=10, where=where)
    if high_precision:
        if (len(payload) - data_offset) % 2:
            raise ProtocolError(f"16-bit bins: expected an even number of bytes, found {len(payload) - data_offset}",
                                offset=data_offset, where=where)
        bins = np.frombuffer(payload, ">u2" if bins_big_endian else "<u2", offset=data_offset).astype(np.uint16)
        bins.flags.writeable = False
    else:
        bins = np.frombuffer(payload, np.uint8, offset=data_offset)
    return FftRow(sweep_counter, azimuth, seconds * _NS_PER_S + split_ns, bins)


class MessageParser:
    """Split a TCP byte stream into Colossus messages, incrementally and in bounded memory.

    Feed bytes as they arrive, in chunks of any size, and iterate the parser (or
    :meth:`messages`) for every message completed so far; a message may span many feeds and
    one feed may hold many messages. Bytes that do not start a signature are discarded up to
    the next possible signature start and counted in :attr:`bytes_skipped` (§3).

    A header whose type is 0 (:class:`InvalidMessageType`) or whose payload length exceeds
    ``max_payload_bytes`` (:class:`OversizedMessage`) is rejected as soon as its 22 bytes have
    arrived, without waiting for, or allocating, the declared length. Before raising, the parser
    drops the bad header's first signature byte, so it has already resynchronised: iterating
    again goes on from the next signature, and the rest of the bad header and whatever followed
    it until then count as skipped. A corrupt header thus costs one message, never the session.
    Pass ``on_error`` to :meth:`messages` to receive these errors instead and keep iterating.

    The version byte is passed on, not checked (radars accept version 0 from clients, §3).

    Memory bound: the internal buffer never holds more than
    ``max_payload_bytes + HEADER_SIZE + len(chunk)`` bytes, ``chunk`` being the latest fed. To
    keep it, :meth:`feed` refuses more data (:class:`RuntimeError`) once the buffer holds
    ``max_payload_bytes + HEADER_SIZE`` bytes, which happens only if the caller feeds without
    iterating the messages out in between (or stops iterating at a :class:`ProtocolError`
    without iterating again).

    Parameters
    ----------
    max_payload_bytes : int
        Longest payload accepted (§8.1: 1,048,576).

    Attributes
    ----------
    bytes_skipped : int
        Bytes discarded so far while looking for a signature.
    """

    def __init__(self, max_payload_bytes: int = MAX_PAYLOAD_BYTES) -> None:
        _check_int("max_payload_bytes", max_payload_bytes, 0, _U32_MAX)
        self.max_payload_bytes = max_payload_bytes
        self.bytes_skipped = 0
        self._buffer = bytearray()
        self._buffer_offset = 0  # stream offset of self._buffer[0]

    @property
    def buffered_bytes(self) -> int:
        """Bytes held: a message (or signature) not yet complete, or messages not yet iterated."""
        return len(self._buffer)

    @property
    def bytes_fed(self) -> int:
        """Bytes fed since the parser was made."""
        return self._buffer_offset + len(self._buffer)

    def feed(self, data: bytes) -> None:
        """Append received bytes, discarding any that cannot start a signature.

        Raises
        ------
        RuntimeError
            If ``max_payload_bytes + HEADER_SIZE`` bytes are already held (see the class notes).
        """
        limit = self.max_payload_bytes + HEADER_SIZE
        if len(self._buffer) >= limit:
            raise RuntimeError(f"MessageParser holds {len(self._buffer)} bytes, its limit of {limit} before a "
                               "feed; iterate messages() (again after a ProtocolError) before feeding more")
        self._buffer += data
        self._skip_to_signature()

    def messages(self, on_error: Callable[[ProtocolError], object] | None = None) -> Iterator[Message]:
        """Yield each complete message held, in stream order, removing it from the buffer.

        Parameters
        ----------
        on_error : callable, optional
            Called with each :class:`ProtocolError` instead of raising it; iteration goes on.

        Yields
        ------
        Message
            ``(message_type, version, payload)``.

        Raises
        ------
        InvalidMessageType, OversizedMessage
            For a bad header, unless ``on_error`` is given; the parser has resynchronised.
        """
        buffer = self._buffer
        while True:
            self._skip_to_signature()
            if len(buffer) < HEADER_SIZE:
                return
            version, message_type, length = _HEADER_FIELDS.unpack_from(buffer, len(SIGNATURE))
            error = None
            if message_type == 0:
                error = InvalidMessageType("message type: expected 1 to 255, found 0 (invalid, §4)",
                                           offset=self._buffer_offset + 17, where="stream")
            elif length > self.max_payload_bytes:
                error = OversizedMessage(f"payload length of message type {message_type}: expected at most "
                                         f"{self.max_payload_bytes} bytes, found {length}",
                                         offset=self._buffer_offset + 18, where="stream")
            if error is not None:
                self._discard(1, skipped=True)
                if on_error is None:
                    raise error
                on_error(error)
                continue
            end = HEADER_SIZE + length
            if len(buffer) < end:
                return
            payload = bytes(buffer[HEADER_SIZE:end])
            self._discard(end, skipped=False)
            yield Message(message_type, version, payload)

    def __iter__(self) -> Iterator[Message]:
        return self.messages()

    def _skip_to_signature(self) -> None:
        """Discard the bytes before the first place where a signature starts or may start."""
        buffer = self._buffer
        if buffer.startswith(SIGNATURE) or SIGNATURE.startswith(buffer):
            return
        start = buffer.find(SIGNATURE, 1)
        if start < 0:
            # no whole signature: keep a tail that may be its beginning (its only 0x00 is byte 0)
            start = buffer.find(SIGNATURE[:1], max(1, len(buffer) - len(SIGNATURE) + 1))
            while start >= 0 and not SIGNATURE.startswith(buffer[start:]):
                start = buffer.find(SIGNATURE[:1], start + 1)
            if start < 0:
                start = len(buffer)
        self._discard(start, skipped=True)

    def _discard(self, count: int, *, skipped: bool) -> None:
        del self._buffer[:count]
        self._buffer_offset += count
        if skipped:
            self.bytes_skipped += count


def _fixed_part(payload: bytes, size: int, section: str, where: str) -> bytes:
    """Return the payload as bytes, checking that it holds a fixed part of ``size`` bytes."""
    payload = bytes(payload)
    if len(payload) < size:
        raise ProtocolError(f"expected at least {size} bytes (the fixed part, {section}), found {len(payload)}",
                            offset=len(payload), where=where)
    return payload


def _check_int(field: str, value: object, low: int, high: int) -> None:
    if not isinstance(value, Integral) or isinstance(value, bool):
        raise ParameterError(field, f"expected an integer, found {value!r}")
    check_range(field, value, low=low, high=high)


def _check_float(field: str, value: object) -> None:
    if not (isinstance(value, (Integral, float, np.floating)) and math.isfinite(value)
            and abs(value) <= _FLOAT32_MAX):
        raise ParameterError(field, f"expected a finite number within float32 range, found {value!r}")


def _protobuf_key(number: int, wire_type: int) -> bytes:
    return _encode_varint(number << 3 | wire_type)


def _encode_varint(value: int) -> bytes:
    """Protobuf base-128 varint of a non-negative integer, least significant group first."""
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _read_varint(data: bytes, pos: int, base: int, where: str) -> tuple[int, int]:
    """Decode the varint at ``data[pos]``; return it and the position after it."""
    value = 0
    for shift in range(0, 70, 7):
        if pos >= len(data):
            raise ProtocolError("protobuf varint: expected another byte (the last had its continuation "
                                "bit set), found the end of the data", offset=base + pos, where=where)
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            if value >> 64:
                break
            return value, pos
    raise ProtocolError("protobuf varint: expected at most 64 bits in at most 10 bytes, found more",
                        offset=base + pos - 1, where=where)


def _protobuf_fields(data: bytes, base: int, where: str) -> list[tuple[int, int, int | bytes, int, int]]:
    """Split a protobuf message into fields, without knowing its schema.

    Parameters
    ----------
    data : bytes
    base : int
        Offset of ``data`` in the payload, for error messages.
    where : str
        The payload's name, for error messages.

    Returns
    -------
    list of (number, wire_type, value, start, end)
        ``value`` is an int for varints and the raw bytes otherwise (little-endian for the fixed
        widths, the content for length-delimited fields); ``data[start:end]`` is the whole field.
    """
    fields, pos = [], 0
    while pos < len(data):
        start = pos
        key, pos = _read_varint(data, pos, base, where)
        number, wire_type = key >> 3, key & 7
        if number == 0:
            raise ProtocolError("protobuf field key: expected a field number of at least 1, found 0",
                                offset=base + start, where=where)
        if wire_type == _VARINT:
            value, pos = _read_varint(data, pos, base, where)
        else:
            if wire_type == _LENGTH_DELIMITED:
                size, pos = _read_varint(data, pos, base, where)
            elif wire_type in (_FIXED64, _FIXED32):
                size = 8 if wire_type == _FIXED64 else 4
            else:
                raise ProtocolError(f"protobuf field {number}: expected wire type 0, 1, 2 or 5, found {wire_type}",
                                    offset=base + start, where=where)
            if size > len(data) - pos:
                raise ProtocolError(f"protobuf field {number}: expected {size} bytes of value, found "
                                    f"{len(data) - pos} left", offset=base + pos, where=where)
            value, pos = data[pos:pos + size], pos + size
        fields.append((number, wire_type, value, start, pos))
    return fields


def _expect_wire_type(number: int, name: str, found: int, expected: int, offset: int, where: str) -> None:
    if found != expected:
        raise ProtocolError(f"protobuf field {number} ({name}): expected wire type {expected}, found {found}",
                            offset=offset, where=where)
