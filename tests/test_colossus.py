"""The Colossus wire codec: worked examples of navtech-protocol.md, round trips and the stream parser."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from radarmap_plugins.navtech import codec as c
from radarmap_plugins.navtech.codec import (
    HEADER_SIZE,
    SIGNATURE,
    FftRow,
    InvalidMessageType,
    MessageParser,
    MessageType,
    OversizedMessage,
    ProtocolError,
    RadarConfiguration,
)

# navtech-protocol.md §3, §5.2 and §6.3
START_FFT_EXAMPLE = bytes.fromhex("00010303 07070f0f 1f1f3f3f 7f7ffefe 0115 00000000")
CONFIGURATION_EXAMPLE = bytes.fromhex(
    "00010303 07070f0f 1f1f3f3f 7f7ffefe 010a 0000001b"
    "0190 01b6 1ac0 15e0 0fa0 0640 3f800000 00000000 4801 559b71333d")
FFT_EXAMPLE = bytes.fromhex(
    "00010303 07070f0f 1f1f3f3f 7f7ffefe 011e 00000011"
    "000e 0001 000e 00f15365 0065cd1d 0a141e")
CIR304H = RadarConfiguration(azimuth_samples=400, bin_size_m=0.043809514, range_in_bins=6848, encoder_size=5600,
                             rotation_hz=4.0, packet_rate=1600)
FIXED_PART = CONFIGURATION_EXAMPLE[HEADER_SIZE:HEADER_SIZE + 20]


def float32(value: float) -> float:
    return float(np.float32(value))


def parse_all(parser: MessageParser, chunks) -> list[c.Message]:
    """Feed chunks one by one, iterating after each feed (again after each ProtocolError)."""
    out = []
    for chunk in chunks:
        parser.feed(chunk)
        out.extend(drain(parser))
    return out


def drain(parser: MessageParser) -> list[c.Message]:
    """Iterate until the iteration ends without error; each error must have moved the parser on."""
    out = []
    for _ in range(parser.buffered_bytes + 1):
        try:
            for message in parser:
                out.append(message)
        except ProtocolError:
            continue
        return out
    raise AssertionError("the parser raised again and again without resynchronising")


# --- framing ---------------------------------------------------------------------------------

def test_header_worked_example():
    assert c.encode_message(MessageType.START_FFT_DATA) == START_FFT_EXAMPLE
    assert len(SIGNATURE) == 16 and HEADER_SIZE == 22 and c.DEFAULT_PORT == 6317
    assert c.encode_message(200, b"abc", version=0) == SIGNATURE + bytes([0, 200, 0, 0, 0, 3]) + b"abc"


@pytest.mark.parametrize("kwargs", [dict(message_type=0), dict(message_type=256), dict(message_type=30, version=-1)])
def test_encode_message_rejects_bad_header_fields(kwargs):
    with pytest.raises(ValueError, match="message_type|version"):
        c.encode_message(**kwargs)


# --- configuration (type 10) -----------------------------------------------------------------

def test_configuration_worked_example():
    assert c.encode_message(MessageType.CONFIGURATION, c.encode_configuration(CIR304H)) == CONFIGURATION_EXAMPLE
    decoded = c.decode_configuration(CONFIGURATION_EXAMPLE[HEADER_SIZE:])
    assert decoded == RadarConfiguration(400, float32(0.043809514), 6848, 5600, 4.0, 1600, 1.0, 0.0, 1)
    assert decoded.bin_size_m != 0.0438  # the protobuf's exact value wins over the tenths of mm (438)


@given(azimuth_samples=st.integers(1, 0xFFFF), bin_size_tenth_mm=st.integers(1, 0xFFFF),
       range_in_bins=st.integers(0, 0xFFFF), encoder_size=st.integers(1, 0xFFFF),
       rotation_mhz=st.integers(0, 0xFFFF), packet_rate=st.integers(0, 0xFFFF),
       gain=st.floats(width=32, allow_nan=False, allow_infinity=False),
       offset=st.floats(width=32, allow_nan=False, allow_infinity=False),
       data_width=st.sampled_from([1, 2]), extra=st.sampled_from([b"", b"\x0a\x03\x08\xcf\x01", b"\x38\x96\x01"]))
@settings(max_examples=150, deadline=None)
def test_configuration_round_trip(azimuth_samples, bin_size_tenth_mm, range_in_bins, encoder_size, rotation_mhz,
                                  packet_rate, gain, offset, data_width, extra):
    config = RadarConfiguration(azimuth_samples, float32(bin_size_tenth_mm / 1e4), range_in_bins, encoder_size,
                                rotation_mhz / 1e3, packet_rate, gain, offset, data_width, extra)
    payload = c.encode_configuration(config)
    assert c.decode_configuration(payload) == config
    assert struct.unpack(">6H", payload[:12]) == (azimuth_samples, bin_size_tenth_mm, range_in_bins, encoder_size,
                                                   rotation_mhz, packet_rate)
    assert payload[20:20 + len(extra)] == extra


def test_configuration_without_protobuf_uses_the_fixed_part():
    config = c.decode_configuration(FIXED_PART)
    assert config.bin_size_m == 0.0438 and config.data_width_bytes == 1 and config.other_protobuf_fields == b""
    assert c.decode_configuration(FIXED_PART + b"\x48\x02").data_width_bytes == 2


def test_unknown_protobuf_fields_are_skipped_by_wire_type_and_kept():
    unknown = (b"\x0a\x05\x08\x07\x12\x01x"     # 1: length-delimited RadarModel
               b"\x2d\x00\x00\x80\x3f"          # 5: fixed32 rangeresolutionhz
               b"\x38\xac\x02"                  # 7: varint autotunevalue 300
               b"\x79" + bytes(range(8))        # 15: a 64-bit field
               + b"\x60\x01")                   # 12: varint staringmode
    payload = FIXED_PART + b"\x48\x02" + unknown[:7] + b"\x55" + struct.pack("<f", 0.04381) + unknown[7:]
    config = c.decode_configuration(payload)
    assert (config.data_width_bytes, config.bin_size_m, config.other_protobuf_fields) == (2, float32(0.04381),
                                                                                          unknown)
    assert c.decode_configuration(c.encode_configuration(config)) == config
    # protobuf semantics: the last occurrence of a scalar field wins
    assert c.decode_configuration(FIXED_PART + b"\x48\x02\x48\x01").data_width_bytes == 1


@pytest.mark.parametrize("protobuf, offset, message", [
    (b"\x48", 21, "expected another byte"),                    # truncated varint value
    (b"\xc8", 21, "expected another byte"),                    # truncated key
    (b"\x48" + b"\xff" * 10 + b"\x01", 30, "at most 64 bits"),  # over-long varint
    (b"\x48" + b"\xff" * 9 + b"\x7f", 30, "at most 64 bits"),  # ten bytes, but more than 64 bits
    (b"\x0a\x05abc", 22, "expected 5 bytes of value, found 3"),  # length beyond the payload
    (b"\x55\x00\x00", 21, "expected 4 bytes of value, found 2"),
    (b"\x49" + bytes(7), 21, "expected 8 bytes of value, found 7"),
    (b"\x4b", 20, "found 3"), (b"\x4c", 20, "found 4"), (b"\x4e", 20, "found 6"), (b"\x4f", 20, "found 7"),
    (b"\x00", 20, "field number of at least 1"),
    (b"\x38\x01\x4d\x01\x00\x00\x00", 22, "field 9 \\(datawidth\\): expected wire type 0, found 5"),
    (b"\x50\x01", 20, "field 10 \\(rangeresolutionmetres\\): expected wire type 5, found 0"),
    (b"\x48\x03", 20, "expected 1 or 2, found 3"),
    (b"\x55" + struct.pack("<f", float("nan")), 20, "expected a bin size"),
    (b"\x55" + struct.pack("<f", 0.0), 20, "expected a bin size"),
    (b"\x55" + struct.pack("<f", 7.0), 20, "expected a bin size"),
])
def test_malformed_protobuf_is_a_clear_error(protobuf, offset, message):
    with pytest.raises(ProtocolError, match=message) as info:
        c.decode_configuration(FIXED_PART + protobuf)
    assert info.value.offset == offset
    assert str(info.value).startswith(f"configuration payload byte {offset}: ")


@pytest.mark.parametrize("payload, offset, message", [
    (FIXED_PART[:19], 19, "expected at least 20 bytes"),
    (b"\x00\x00" + FIXED_PART[2:], 0, "azimuth_samples"),
    (FIXED_PART[:6] + b"\x00\x00" + FIXED_PART[8:], 6, "encoder_size"),
    (FIXED_PART[:2] + b"\x00\x00" + FIXED_PART[4:], 2, "bin_size_m"),
    (FIXED_PART[:12] + struct.pack(">f", float("inf")) + FIXED_PART[16:], 12, "range_gain"),
])
def test_bad_fixed_part_is_a_clear_error(payload, offset, message):
    with pytest.raises(ProtocolError, match=message) as info:
        c.decode_configuration(payload)
    assert info.value.offset == offset


@pytest.mark.parametrize("change, field", [
    (dict(azimuth_samples=0), "azimuth_samples"), (dict(range_in_bins=70000), "range_in_bins"),
    (dict(bin_size_m=0.0), "bin_size_m"), (dict(bin_size_m=7.0), "bin_size_m"),
    (dict(rotation_hz=-1.0), "rotation_hz"), (dict(range_gain=float("nan")), "range_gain"),
    (dict(data_width_bytes=4), "data_width_bytes"), (dict(packet_rate=1.5), "packet_rate"),
    (dict(other_protobuf_fields=b"\x48\x01"), "other_protobuf_fields"),
    (dict(other_protobuf_fields=b"\x0a\x09"), "other_protobuf_fields"),
])
def test_configuration_rejects_values_it_cannot_encode(change, field):
    fields = dict(azimuth_samples=400, bin_size_m=0.0438, range_in_bins=6848, encoder_size=5600, rotation_hz=4.0,
                  packet_rate=1600)
    with pytest.raises(ValueError, match=f"^{field}: "):
        RadarConfiguration(**{**fields, **change})


# --- FFT data (types 30, 31) ---------------------------------------------------------------

def test_fft_worked_example():
    row = FftRow(sweep_counter=1, azimuth=14, timestamp_ns=1_700_000_000_500_000_000,
                 bins=np.array([10, 20, 30], np.uint8))
    assert c.encode_message(MessageType.FFT_DATA, c.encode_fft(row, high_precision=False)) == FFT_EXAMPLE
    decoded = c.decode_fft(FFT_EXAMPLE[HEADER_SIZE:], high_precision=False)
    assert decoded == row and decoded.bins.dtype == np.uint8 and not decoded.bins.flags.writeable


@pytest.mark.parametrize("high_precision, big_endian", [(False, True), (True, True), (True, False)])
@pytest.mark.parametrize("timestamps_big_endian", [False, True])
def test_fft_round_trip(high_precision, big_endian, timestamps_big_endian):
    rng = np.random.default_rng(7)
    dtype = np.uint16 if high_precision else np.uint8
    bins = rng.integers(0, np.iinfo(dtype).max + 1, 6848).astype(dtype)
    row = FftRow(65535, 5586, int(rng.integers(0, 2**32)) * 10**9 + 999_999_999, bins)
    options = dict(high_precision=high_precision, bins_big_endian=big_endian)
    payload = c.encode_fft(row, **options, timestamps_big_endian=timestamps_big_endian)
    assert len(payload) == 14 + bins.size * bins.itemsize
    seconds, split = divmod(row.timestamp_ns, 10**9)
    assert payload[6:14] == struct.pack(">II" if timestamps_big_endian else "<II", seconds, split)
    decoded = c.decode_fft(payload, **options, timestamps_big_endian=timestamps_big_endian)
    assert decoded == row and decoded.bins.dtype == dtype and decoded.bins.dtype.isnative
    assert not decoded.bins.flags.writeable


def test_16_bit_bin_byte_order():
    row = FftRow(0, 0, 0, np.array([0x0102, 0xA0B0], np.uint16))
    big = c.encode_fft(row, high_precision=True)
    little = c.encode_fft(row, high_precision=True, bins_big_endian=False)
    assert big[14:] == bytes.fromhex("0102a0b0") and little[14:] == bytes.fromhex("0201b0a0")
    assert c.decode_fft(big, high_precision=True, bins_big_endian=False).bins.tolist() == [0x0201, 0xB0A0]
    widened = c.encode_fft(FftRow(0, 0, 0, np.array([1, 255], np.uint8)), high_precision=True)
    assert widened[14:] == bytes.fromhex("000100ff")


def test_fft_data_offset_is_honoured():
    payload = c.encode_fft(FftRow(3, 28, 5, np.array([1, 2, 3], np.uint8)), high_precision=False)
    longer = struct.pack(">H", 16) + payload[2:14] + b"\xee\xee" + payload[14:]
    assert c.decode_fft(longer, high_precision=False).bins.tolist() == [1, 2, 3]
    everything = struct.pack(">H", 14 + 3) + payload[2:]
    assert c.decode_fft(everything, high_precision=False).bins.size == 0


@pytest.mark.parametrize("high_precision, payload, offset, message", [
    (False, struct.pack(">3H", 13, 0, 0) + bytes(9), 0, "fft_data_offset: expected 14 to 15 .*, found 13"),
    (False, struct.pack(">3H", 18, 0, 0) + bytes(9), 0, "found 18"),
    (True, struct.pack(">3H", 14, 0, 0) + bytes(11), 14, "even number of bytes, found 3"),
    (False, struct.pack(">3H", 14, 0, 0) + struct.pack("<II", 0, 10**9), 10, "below 10\\*\\*9, found 1000000000"),
    (False, bytes(13), 13, "at least 14 bytes"),
])
def test_fft_decode_errors(high_precision, payload, offset, message):
    with pytest.raises(ProtocolError, match=message) as info:
        c.decode_fft(payload, high_precision=high_precision)
    assert info.value.offset == offset


def test_big_endian_timestamps_read_as_little_endian_are_caught():
    # split 999_999_999 read in the wrong order is 0xffc99a3b >= 10**9 (low bytes >= 0x3c are always caught)
    payload = c.encode_fft(FftRow(0, 0, 1_700_000_000_999_999_999, np.zeros(4, np.uint8)), high_precision=False,
                           timestamps_big_endian=True)
    with pytest.raises(ProtocolError, match="other byte order"):
        c.decode_fft(payload, high_precision=False)


def test_fft_row_validation_and_8_bit_encoding_of_16_bit_bins():
    with pytest.raises(ValueError, match="^bins: "):
        FftRow(0, 0, 0, np.zeros(3, np.int16))
    with pytest.raises(ValueError, match="^bins: "):
        FftRow(0, 0, 0, np.zeros((2, 3), np.uint8))
    with pytest.raises(ValueError, match="^azimuth: "):
        FftRow(0, 65536, 0, np.zeros(3, np.uint8))
    with pytest.raises(ValueError, match="^timestamp_ns: "):
        FftRow(0, 0, 2**32 * 10**9, np.zeros(3, np.uint8))
    with pytest.raises(ValueError, match="high_precision=True"):
        c.encode_fft(FftRow(0, 0, 0, np.zeros(3, np.uint16)), high_precision=False)


# --- the stream parser -----------------------------------------------------------------------

SAMPLE_MESSAGES = [
    c.Message(10, 1, CONFIGURATION_EXAMPLE[HEADER_SIZE:]),
    c.Message(1, 1, b""),
    c.Message(30, 1, FFT_EXAMPLE[HEADER_SIZE:]),
    c.Message(31, 0, b"\x00\x0e" + SIGNATURE + b"\x01"),  # a payload holding a signature stays one payload
]
SAMPLE_STREAM = b"".join(m.encode() for m in SAMPLE_MESSAGES)


def test_messages_split_at_every_byte_boundary():
    for cut in range(len(SAMPLE_STREAM) + 1):
        parser = MessageParser()
        assert parse_all(parser, [SAMPLE_STREAM[:cut], SAMPLE_STREAM[cut:]]) == SAMPLE_MESSAGES, cut
        assert parser.bytes_skipped == 0 and parser.buffered_bytes == 0


def test_messages_fed_one_byte_at_a_time_and_all_at_once():
    one_by_one = MessageParser()
    assert parse_all(one_by_one, [SAMPLE_STREAM[i:i + 1] for i in range(len(SAMPLE_STREAM))]) == SAMPLE_MESSAGES
    at_once = MessageParser()
    at_once.feed(SAMPLE_STREAM * 3)
    assert list(at_once) == SAMPLE_MESSAGES * 3 and at_once.bytes_fed == 3 * len(SAMPLE_STREAM)


def test_garbage_before_and_between_messages_is_skipped_and_counted():
    garbage = [b"\xff" * 5, b"\x00\x01\x03\x03abc", b"", b"\x00" * 40, b"\x00\x01"]
    stream = b"".join(g + m.encode() for g, m in zip(garbage, SAMPLE_MESSAGES)) + garbage[-1]
    for chunk in (1, 7, len(stream)):
        parser = MessageParser()
        assert parse_all(parser, [stream[i:i + chunk] for i in range(0, len(stream), chunk)]) == SAMPLE_MESSAGES
        assert parser.bytes_skipped == sum(map(len, garbage[:-1]))
        assert parser.buffered_bytes == 2  # the trailing b"\x00\x01" may yet become a signature


def test_a_signature_prefix_followed_by_garbage_is_not_a_signature():
    for length in range(1, 16):
        stream = SIGNATURE[:length] + b"\x55" * 10 + START_FFT_EXAMPLE
        parser = MessageParser()
        assert parse_all(parser, [stream[:length], stream[length:]]) == [c.Message(21, 1, b"")], length
        assert parser.bytes_skipped == length + 10


def test_oversized_length_is_rejected_without_waiting_and_the_parser_resynchronises():
    parser = MessageParser(max_payload_bytes=100)
    bad = SIGNATURE + bytes([1, 30]) + struct.pack(">I", 0xFFFF_FFFF)
    parser.feed(b"xyz" + bad)
    with pytest.raises(OversizedMessage, match="expected at most 100 bytes, found 4294967295") as info:
        list(parser)
    assert info.value.offset == 3 + 18 and isinstance(info.value, ValueError)
    assert parser.buffered_bytes == HEADER_SIZE - 1
    parser.feed(b"\x07" * 50 + START_FFT_EXAMPLE)
    assert list(parser) == [c.Message(21, 1, b"")]
    assert parser.bytes_skipped == 3 + HEADER_SIZE + 50


def test_a_payload_at_the_limit_is_accepted():
    parser = MessageParser(max_payload_bytes=100)
    assert parse_all(parser, [c.encode_message(40, bytes(100))]) == [c.Message(40, 1, bytes(100))]
    parser.feed(c.encode_message(40, bytes(101)))
    with pytest.raises(OversizedMessage):
        list(parser)


def test_message_type_zero_is_rejected():
    parser = MessageParser()
    parser.feed(SIGNATURE + bytes([1, 0, 0, 0, 0, 0]) + START_FFT_EXAMPLE)
    with pytest.raises(InvalidMessageType, match="found 0") as info:
        next(iter(parser))
    assert info.value.offset == 17
    assert list(parser) == [c.Message(21, 1, b"")] and parser.bytes_skipped == HEADER_SIZE


def test_on_error_reports_and_keeps_going():
    stream = (c.encode_message(1) + SIGNATURE + bytes([1, 0, 0, 0, 0, 0]) + c.encode_message(30, bytes(20))
              + SIGNATURE + bytes([1, 31, 0, 0, 1, 0]) + c.encode_message(22))
    errors = []
    parser = MessageParser(max_payload_bytes=64)
    parser.feed(stream)
    types = [m.message_type for m in parser.messages(on_error=errors.append)]
    assert types == [1, 30, 22]
    assert [type(e) for e in errors] == [InvalidMessageType, OversizedMessage]
    assert [e.offset for e in errors] == [HEADER_SIZE + 17, 3 * HEADER_SIZE + 20 + 18]


def test_feeding_without_iterating_is_refused_at_the_bound():
    parser = MessageParser(max_payload_bytes=64)
    message = c.encode_message(40, bytes(30))
    parser.feed(message)
    parser.feed(message)  # 52 bytes held, below the limit of 64 + 22
    assert parser.buffered_bytes == 2 * len(message)
    with pytest.raises(RuntimeError, match="iterate messages"):
        parser.feed(message)
    assert parser.buffered_bytes == 2 * len(message)
    assert len(list(parser)) == 2
    parser.feed(message)
    assert list(parser) == [c.Message(40, 1, bytes(30))]


# --- properties --------------------------------------------------------------------------------

MAX_PAYLOAD = 48
valid_messages = st.builds(
    c.Message, st.integers(1, 255), st.integers(0, 255),
    st.binary(max_size=MAX_PAYLOAD) | st.binary(min_size=MAX_PAYLOAD - 4, max_size=MAX_PAYLOAD))


def header(message_type: int, length: int) -> bytes:
    return SIGNATURE + bytes([1, message_type]) + struct.pack(">I", length)


oversized = st.just(MAX_PAYLOAD + 1) | st.integers(MAX_PAYLOAD + 1, 2**32 - 1)
bad_headers = st.builds(header, st.just(0), st.integers(0, 2**32 - 1)) | st.builds(header, st.integers(1, 255), oversized)
pieces = st.one_of(
    st.binary(max_size=40),
    st.sampled_from([SIGNATURE[:k] for k in range(1, 17)]),
    valid_messages.map(c.Message.encode),
    bad_headers)


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({min(cut, len(data)) for cut in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])]


def check_stream(stream: bytes, cuts: list[int]) -> list[c.Message]:
    """Parse in chunks, checking the memory bound after every feed and that every byte is accounted for."""
    parser, out = MessageParser(max_payload_bytes=MAX_PAYLOAD), []
    for chunk in chunked(stream, cuts):
        parser.feed(chunk)
        assert parser.buffered_bytes <= MAX_PAYLOAD + HEADER_SIZE + len(chunk)
        out.extend(drain(parser))
        assert parser.buffered_bytes < MAX_PAYLOAD + HEADER_SIZE
    framed = sum(HEADER_SIZE + len(m.payload) for m in out)
    assert parser.bytes_skipped + framed + parser.buffered_bytes == len(stream)
    return out


@given(st.lists(pieces, max_size=12).map(b"".join), st.lists(st.integers(0, 700), max_size=12))
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_any_stream_in_any_chunking_yields_only_framed_substrings(stream, cuts):
    position = 0
    for message in check_stream(stream, cuts):
        assert message.message_type != 0 and len(message.payload) <= MAX_PAYLOAD
        found = stream.find(message.encode(), position)
        assert found >= 0, message
        position = found + HEADER_SIZE + len(message.payload)


@given(st.lists(st.tuples(st.binary(max_size=30).filter(lambda g: SIGNATURE not in g), valid_messages), max_size=8),
       st.binary(max_size=30).filter(lambda g: SIGNATURE not in g), st.lists(st.integers(0, 700), max_size=12))
@settings(max_examples=300, deadline=None)
def test_valid_messages_between_garbage_all_come_out_in_order(pairs, tail, cuts):
    stream = b"".join(garbage + message.encode() for garbage, message in pairs) + tail
    assert check_stream(stream, cuts) == [message for _, message in pairs]
