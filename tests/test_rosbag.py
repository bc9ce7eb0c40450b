"""The ``rosbag`` source, on bags written here with rosbags' writers from a synthetic radar."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import textwrap
from dataclasses import dataclass

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags import rosbag1, rosbag2  # noqa: E402

from radarmap import ConfigError, DataError  # noqa: E402
from radarmap.formats import oxford  # noqa: E402
from radarmap_plugins.navtech.counts import counts_to_power  # noqa: E402
from radarmap_plugins.rosbag.decoding import Geometry  # noqa: E402
from radarmap_plugins.rosbag.messages import message_typestore  # noqa: E402
from radarmap_plugins.rosbag.source import RosbagSource  # noqa: E402

ENCODER_SIZE = 5600
AZIMUTHS = 8
STEP = ENCODER_SIZE // AZIMUTHS
OFFSET = 13                               # Oxford's encoder counts are 14 k + 13
T0_NS = 1_700_000_000_123_456_789
PERIOD_NS = 31_250_123                    # not whole microseconds: the conversion must floor

FFT = "navtech_msgs/msg/RadarFftDataMsg"
FFT_BYTES = "messages/msg/RadarFftDataMessage"
CONFIG = "navtech_msgs/msg/RadarConfigurationMsg"
CONFIG_BYTES = "messages/msg/RadarConfigurationMessage"
BSCAN = "navtech_msgs/msg/RadarBScanMsg"
ROS1_FFT = "nav_ross/msg/FFTData"
ROS1_FFT16 = "nav_ross/msg/HighPrecisionFFTData"
NAV_MSG = "nav_ross/msg/nav_msg"
IMAGE = "sensor_msgs/msg/Image"


@dataclass
class Radar:
    """Azimuth records in arrival order, and which of them form the complete revolutions."""

    encoder: np.ndarray
    time_ns: np.ndarray
    counts: np.ndarray
    revolutions: list[slice]


def synthetic_radar(*, first: int = 5, full: int = 3, last: int = 3, n_bins: int = 6, bits: int = 8,
                    seed: int = 0) -> Radar:
    """A first partial revolution from azimuth ``first`` (none if 0), ``full`` whole ones, ``last`` azimuths more."""
    slots = np.concatenate([np.arange(first, AZIMUTHS if first else 0), np.tile(np.arange(AZIMUTHS), full),
                            np.arange(last)])
    n = slots.size
    counts = np.random.default_rng(seed).integers(0, 2**bits, (n, n_bins), dtype=np.uint8 if bits == 8 else np.uint16)
    start = AZIMUTHS - first if first else 0
    return Radar(slots * STEP + OFFSET, T0_NS + np.arange(n, dtype=np.int64) * PERIOD_NS, counts,
                 [slice(start + k * AZIMUTHS, start + (k + 1) * AZIMUTHS) for k in range(full)])


def stamp(store, ns: int, ros2: bool):
    time = store.types["builtin_interfaces/msg/Time"](sec=int(ns // 10**9), nanosec=int(ns % 10**9))
    extra = {} if ros2 else {"seq": 0}
    return store.types["std_msgs/msg/Header"](stamp=time, frame_id="navtech", **extra)


def write_bag(path, topics: dict[str, str], messages: list[tuple[str, int, object]], *, ros2: bool):
    """Write ``messages`` (topic, receive time in ns, message) with the source's own definitions."""
    store = message_typestore(ros2=ros2)
    writer = rosbag2.Writer(path, version=9) if ros2 else rosbag1.Writer(path)
    with writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=store)
                       for topic, msgtype in topics.items()}
        for topic, time_ns, msg in messages:
            serialize = store.serialize_cdr if ros2 else store.serialize_ros1
            writer.write(connections[topic], time_ns, serialize(msg, topics[topic]))
    return path


def be(value: int, size: int) -> np.ndarray:
    return np.frombuffer(int(value).to_bytes(size, "big"), dtype=np.uint8)


def fft_messages(store, radar: Radar, msgtype: str, *, ros2: bool) -> list[object]:
    Msg = store.types[msgtype]
    out = []
    for enc, ns, bins in zip(radar.encoder, radar.time_ns, radar.counts):
        seconds, split = int(ns // 10**9), int(ns % 10**9)
        if msgtype == FFT:
            msg = Msg(header=stamp(store, 0, ros2), angle=0.0, azimuth=int(enc), sweep_counter=0,
                      ntp_seconds=seconds, ntp_split_seconds=split, data=bins, data_length=bins.size)
        elif msgtype == FFT_BYTES:
            msg = Msg(header=stamp(store, 0, ros2), angle=be(0, 2), azimuth=be(enc, 2), sweep_counter=be(0, 2),
                      ntp_seconds=be(seconds, 4), ntp_split_seconds=be(split, 4), data=bins,
                      data_length=be(bins.size, 2))
        else:
            msg = Msg(header=stamp(store, ns, ros2), angle=0.0, azimuth=int(enc), sweepCounter=0,
                      size=14 + bins.nbytes, data=bins)
        out.append(msg)
    return out


def navtech_config(store, *, bin_size: float = 438.0, azimuth_samples: int = AZIMUTHS):
    return store.types[CONFIG](header=stamp(store, 0, True), azimuth_samples=azimuth_samples,
                               encoder_size=ENCODER_SIZE, azimuth_offset=0, bin_size=bin_size, range_in_bins=6,
                               expected_rotation_rate=4000, range_gain=1.0, range_offset=0.0)


def nav_msg(store):
    return store.types[NAV_MSG](range_resolution=0.0596, AzimuthSamples=AZIMUTHS, EncoderSize=ENCODER_SIZE,
                                BinSize=596, RangeInBins=6, ExpectedRotationRate=4000)


def stream(topic: str, messages: list[object], radar: Radar) -> list[tuple[str, int, object]]:
    return [(topic, int(ns) + 500_000, msg) for ns, msg in zip(radar.time_ns, messages)]


def source(path, context, **params) -> RosbagSource:
    return RosbagSource(RosbagSource.Params(path=path, **params), context=context)


def assert_scans(scans, radar: Radar, *, resolution_m: float, db_per_count: float = 0.5):
    assert len(scans) == len(radar.revolutions)
    for index, (scan, rows) in enumerate(zip(scans, radar.revolutions)):
        np.testing.assert_array_equal(scan.power, 10.0 ** (radar.counts[rows] * db_per_count / 10.0))
        np.testing.assert_array_equal(scan.azimuths_rad, -2.0 * np.pi * radar.encoder[rows] / ENCODER_SIZE)
        np.testing.assert_array_equal(scan.azimuth_timestamps_us, radar.time_ns[rows] // 1000)
        assert scan.timestamp_us == radar.time_ns[rows][0] // 1000
        assert scan.resolution_m == resolution_m and scan.index == index
        assert scan.pose.as_array().tolist() == [0.0, 0.0, 0.0] and np.all(scan.poses_per_azimuth() == 0)


def drop_definitions(bag, prefix: str) -> None:
    """Make a ROS 2 bag like one recorded without the message definitions of a package."""
    with sqlite3.connect(next(bag.glob("*.db3"))) as db:
        assert db.execute("DELETE FROM message_definitions WHERE topic_type LIKE ?", (prefix + "%",)).rowcount > 0


@pytest.mark.parametrize("definitions", ["carried", "registered"])
@pytest.mark.parametrize("bin_size, resolution_m", [(438.0, 0.0438), (0.043809514, 0.043809514)])
def test_ros2_fft_messages(tmp_path, context, definitions, bin_size, resolution_m):
    radar = synthetic_radar()
    store = message_typestore(ros2=True)
    chatter = store.types["std_msgs/msg/String"](data="hello")
    messages = ([("/radar_data/configuration_data", 1, navtech_config(store, bin_size=bin_size)),
                 ("/chatter", 2, chatter)]
                + stream("/radar_data/fft_data", fft_messages(store, radar, FFT, ros2=True), radar))
    bag = write_bag(tmp_path / "bag", {"/radar_data/fft_data": FFT, "/radar_data/configuration_data": CONFIG,
                                       "/chatter": "std_msgs/msg/String"}, messages, ros2=True)
    if definitions == "registered":
        drop_definitions(bag, "navtech_msgs/")
    reader = source(bag, context)
    assert (reader.topic, reader.config_topic) == ("/radar_data/fft_data", "/radar_data/configuration_data")
    scans = list(reader)
    assert_scans(scans, radar, resolution_m=resolution_m)
    assert reader.n_scans_yielded == 3 and reader.missing_azimuths == 0
    assert reader.report()["discarded_partial_revolutions"] == 2
    assert reader.geometry == Geometry(AZIMUTHS, ENCODER_SIZE, resolution_m)


def test_ros2_byte_array_fft_messages(tmp_path, context):
    radar = synthetic_radar(first=0, last=1)
    store = message_typestore(ros2=True)
    config = store.types[CONFIG_BYTES](header=stamp(store, 0, True), azimuth_samples=be(AZIMUTHS, 2),
                                       encoder_size=be(ENCODER_SIZE, 2),
                                       bin_size=np.frombuffer(np.float64(596.0).tobytes(), np.uint8),
                                       range_in_bins=be(6, 2), expected_rotation_rate=be(4000, 2))
    messages = [("/config", 1, config)] + stream("/fft", fft_messages(store, radar, FFT_BYTES, ros2=True), radar)
    bag = write_bag(tmp_path / "bag", {"/fft": FFT_BYTES, "/config": CONFIG_BYTES}, messages, ros2=True)
    drop_definitions(bag, "")               # a bag without any definitions: all come from the source's own
    reader = source(bag, context)
    # a first revolution that starts at azimuth 0 is complete and kept
    assert_scans(list(reader), radar, resolution_m=0.0596)
    assert reader.report()["discarded_partial_revolutions"] == 1


def test_ros2_b_scan_images(tmp_path, context):
    radar = synthetic_radar(first=0, last=0, n_bins=5, bits=16)
    store = message_typestore(ros2=True)
    messages = []
    for rows in radar.revolutions:
        counts = radar.counts[rows]
        image = store.types[IMAGE](header=stamp(store, 0, True), height=AZIMUTHS, width=5, encoding="mono16",
                                   is_bigendian=1, step=10, data=counts.astype(">u2").view(np.uint8).ravel())
        messages.append(("/radar/b_scan_msg", int(radar.time_ns[rows][-1]), store.types[BSCAN](
            b_scan_img=image, encoder_values=radar.encoder[rows].astype(np.uint16),
            timestamps=radar.time_ns[rows].astype(np.uint64))))
    bag = write_bag(tmp_path / "bag", {"/radar/b_scan_msg": BSCAN}, messages, ros2=True)
    with pytest.raises(ConfigError, match=r"source\.resolution_m: .*bag does not give the range bin size in metres "
                                          r"\(it has no configuration topic"):
        source(bag, context, encoder_size=ENCODER_SIZE)
    reader = source(bag, context, encoder_size=ENCODER_SIZE, resolution_m=0.25, db_per_count_16bit=0.5 / 256)
    assert reader.geometry.azimuth_samples is None       # taken from the image height
    assert_scans(list(reader), radar, resolution_m=0.25, db_per_count=0.5 / 256)
    assert counts_to_power(np.array([5120], np.uint16), 0.5, 0.5 / 256)[0] == 10.0   # 5120/256 x 0.5 dB


@pytest.mark.parametrize("msgtype, bits, db", [(ROS1_FFT, 8, 0.5), (ROS1_FFT16, 16, 0.002)])
def test_ros1_fft_messages(tmp_path, context, msgtype, bits, db):
    radar = synthetic_radar(bits=bits)
    store = message_typestore(ros2=False)
    messages = ([("/Navtech/Configuration_Topic", 1, nav_msg(store))]
                + stream("/Navtech/FFTData", fft_messages(store, radar, msgtype, ros2=False), radar))
    bag = write_bag(tmp_path / "radar.bag", {"/Navtech/FFTData": msgtype, "/Navtech/Configuration_Topic": NAV_MSG},
                    messages, ros2=False)
    reader = source(bag, context, **({"db_per_count_16bit": db} if bits == 16 else {}))
    assert_scans(list(reader), radar, resolution_m=0.0596, db_per_count=db)


def test_ros1_polar_image_in_oxford_layout(tmp_path, context):
    store = message_typestore(ros2=False)
    messages = [("/Navtech/Configuration_Topic", 1, nav_msg(store)),
                ("/camera", 2, store.types[IMAGE](header=stamp(store, 0, False), height=1, width=1, encoding="rgb8",
                                                  is_bigendian=0, step=3, data=np.zeros(3, np.uint8)))]
    radar = synthetic_radar(first=0, last=0, full=4, n_bins=7)
    for k, rows in enumerate(radar.revolutions):
        png = tmp_path / f"{k}.png"
        valid = np.arange(AZIMUTHS) != 3 if k == 2 else None     # an interpolated row counts as missing
        oxford.encode_polar_png(png, radar.time_ns[rows] // 1000, radar.encoder[rows], radar.counts[rows], valid)
        pixels = np.asarray(oxford.Image.open(png))
        image = store.types[IMAGE](header=stamp(store, 0, False), height=pixels.shape[0], width=pixels.shape[1],
                                   encoding="mono8", is_bigendian=0, step=pixels.shape[1], data=pixels.ravel())
        messages.append(("/Navtech/Polar", int(radar.time_ns[rows][-1]), image))
    bag = write_bag(tmp_path / "polar.bag", {"/Navtech/Polar": IMAGE, "/camera": IMAGE,
                                             "/Navtech/Configuration_Topic": NAV_MSG}, messages, ros2=False)
    with pytest.raises(DataError, match=r"polar\.bag: 2 topics could hold the radar: /Navtech/Polar "
                                        r"\(sensor_msgs/msg/Image\), /camera \(sensor_msgs/msg/Image\); choose one"):
        source(bag, context)
    reader = source(bag, context, topic="/Navtech/Polar")
    scans = list(reader)
    assert reader.missing_azimuths == 1
    del radar.revolutions[2]
    assert_scans(scans, radar, resolution_m=0.0596)
    with pytest.raises(DataError, match=r"topic '/camera', message 0: image\.encoding: is 'rgb8', expected one of "
                                        r"mono8, 8UC1"):
        list(source(bag, context, topic="/camera"))


def fft_bag(path, radar: Radar, *, topics=("/fft",), edit=None, config: bool = True):
    """A ROS 2 bag of navtech FFT messages on ``topics``; ``edit(index, msg)`` may alter messages."""
    store = message_typestore(ros2=True)
    messages = [("/config", 1, navtech_config(store))] if config else []
    for topic in topics:
        msgs = fft_messages(store, radar, FFT, ros2=True)
        if edit is not None:
            msgs = [edit(i, m) for i, m in enumerate(msgs)]
        messages += stream(topic, msgs, radar)
    types = {topic: FFT for topic in topics} | ({"/config": CONFIG} if config else {})
    return write_bag(path, types, messages, ros2=True)


def test_missing_azimuths_are_counted_and_their_revolution_dropped(tmp_path, context):
    radar = synthetic_radar(full=3)
    lost = {radar.revolutions[1].start + 2, radar.revolutions[1].start + 5}
    keep = np.array([i not in lost for i in range(radar.encoder.size)])
    thinned = Radar(radar.encoder[keep], radar.time_ns[keep], radar.counts[keep], [])
    bag = fft_bag(tmp_path / "bag", thinned)
    reader = source(bag, context)
    scans = list(reader)
    survivors = Radar(radar.encoder, radar.time_ns, radar.counts, [radar.revolutions[0], radar.revolutions[2]])
    assert_scans(scans, survivors, resolution_m=0.0438)
    assert reader.missing_azimuths == 2
    assert reader.report()["dropped_revolutions"] == 1 and reader.report()["missing_azimuths"] == 2

    # with every revolution incomplete nothing is passed on, and the error says where
    radar = synthetic_radar(full=2)
    sparse = np.ones(radar.encoder.size, bool)
    sparse[[radar.revolutions[0].start + 1, radar.revolutions[1].start + 1]] = False
    bag = fft_bag(tmp_path / "sparse", Radar(radar.encoder[sparse], radar.time_ns[sparse], radar.counts[sparse], []))
    reader = source(bag, context)
    with pytest.raises(DataError, match=r"sparse: topic '/fft', message 3: azimuth: no complete revolution; 2 "
                                        r"revolutions \(the first from message 3 to 9\) lack 2 azimuths in all, of 8"):
        list(reader)
    assert reader.missing_azimuths == 2


def test_inconsistent_bin_count_mid_revolution(tmp_path, context):
    radar = synthetic_radar()

    def shorten(index, msg):
        if index == 6:
            msg.data, msg.data_length = msg.data[:5], 5
        return msg

    bag = fft_bag(tmp_path / "bag", radar, edit=shorten)
    with pytest.raises(DataError, match=r"bag: topic '/fft', message 6: data: has 5 bins of uint8, expected 6 of "
                                        r"uint8 like message 0"):
        list(source(bag, context))

    def lie(index, msg):
        if index == 4:
            msg.data_length = 9
        return msg

    with pytest.raises(DataError, match=r"topic '/fft', message 4: data_length: is 9, but data holds 6 bins"):
        list(source(fft_bag(tmp_path / "lie", radar, edit=lie), context))


def edit(field, value, at):
    """A message editor for fft_bag: set ``field`` of message number ``at`` to ``value``."""
    def apply(index, msg):
        if index == at:
            setattr(msg, field, value)
        return msg
    return apply


def test_bad_encoder_counts_and_timestamps(tmp_path, context):
    radar = synthetic_radar()

    cases = [
        (edit("azimuth", ENCODER_SIZE + 1, 7), r"message 7: azimuth: encoder count 5601 is not below the encoder"),
        (edit("azimuth", int(radar.encoder[4]) + 1, 5),
         r"message 5: azimuth: encoder count 714 falls on azimuth 1, already filled by encoder count 713 "
         r"\(message 4\)"),
        (edit("ntp_seconds", int(radar.time_ns[6] // 10**9) - 1, 6),
         r"message 6: ntp_seconds/ntp_split_seconds: time \d+ µs is earlier than the previous azimuth's"),
        (edit("ntp_split_seconds", 10**9, 2), r"message 2: ntp_split_seconds: is 1000000000, expected nanoseconds"),
    ]
    for k, (change, pattern) in enumerate(cases):
        with pytest.raises(DataError, match=pattern):
            list(source(fft_bag(tmp_path / f"bag{k}", radar, edit=change), context))


def test_skip_drops_the_revolution_of_a_bad_message_and_goes_on(tmp_path, context):
    radar = synthetic_radar(full=4)

    def shorten(index, msg):
        if index == 20:
            msg.data, msg.data_length = msg.data[:5], 5
        return msg

    at = [20, 21, 22, 23]
    cases = [shorten, edit("azimuth", ENCODER_SIZE + 1, at[1]), edit("azimuth", int(radar.encoder[21]), at[2]),
             edit("ntp_split_seconds", 10**9, at[3])]
    for k, change in enumerate(cases):
        bag = fft_bag(tmp_path / f"bag{k}", radar, edit=change)
        reader = source(bag, context, on_bad_scan="skip")
        scans = list(reader)
        hit = [j for j, rows in enumerate(radar.revolutions) if rows.start <= at[k] < rows.stop]
        assert len(hit) == 1 and len(scans) == len(radar.revolutions) - 1
        kept = [rows for j, rows in enumerate(radar.revolutions) if j != hit[0]]
        for scan, rows in zip(scans, kept):
            np.testing.assert_array_equal(scan.azimuth_timestamps_us, radar.time_ns[rows] // 1000)
        assert len(reader.skipped_scans) == 1 and f"message {at[k]}" in reader.skipped_scans[0]
        with pytest.raises(DataError, match=f"message {at[k]}"):
            list(source(bag, context))


def test_configuration_change_within_a_bag(tmp_path, context):
    radar = synthetic_radar()
    store = message_typestore(ros2=True)
    messages = ([("/config", 1, navtech_config(store))]
                + stream("/fft", fft_messages(store, radar, FFT, ros2=True), radar)
                + [("/config", int(radar.time_ns[10]), navtech_config(store, azimuth_samples=16))])
    bag = write_bag(tmp_path / "bag", {"/fft": FFT, "/config": CONFIG}, messages, ros2=True)
    with pytest.raises(DataError, match=r"topic '/config', message 1: azimuth_samples: gives azimuth_samples 16, but "
                                        r"message 0 gave 8; configuration changes within a bag are not supported"):
        list(source(bag, context))
    assert len(list(source(bag, context, azimuth_samples=AZIMUTHS))) == 3


def test_topic_choice_and_missing_geometry(tmp_path, context):
    radar = synthetic_radar()
    two = fft_bag(tmp_path / "two", radar, topics=("/a/fft", "/b/fft"))
    with pytest.raises(DataError, match=r"two: 2 topics could hold the radar: /a/fft \(navtech_msgs/msg/"
                                        r"RadarFftDataMsg\), /b/fft \(navtech_msgs/msg/RadarFftDataMsg\); choose one "
                                        r"with source\.topic"):
        source(two, context)
    assert source(two, context, topic="/b/fft").topic == "/b/fft"
    with pytest.raises(ConfigError, match=r"source\.topic: '/c' is not in .*two; its topics: /a/fft"):
        source(two, context, topic="/c")
    with pytest.raises(ConfigError, match=r"source\.topic: '/config' in .*two has type navtech_msgs/msg/"
                                          r"RadarConfigurationMsg, which the rosbag source does not read"):
        source(two, context, topic="/config")

    store = message_typestore(ros2=True)
    none = write_bag(tmp_path / "none", {"/chatter": "std_msgs/msg/String"},
                     [("/chatter", 1, store.types["std_msgs/msg/String"](data="hi"))], ros2=True)
    with pytest.raises(DataError, match=r"none: no topic of a type the rosbag source reads \(.*\); its topics: "
                                        r"/chatter \(std_msgs/msg/String\)"):
        source(none, context)

    bare = fft_bag(tmp_path / "bare", radar, config=False)
    with pytest.raises(ConfigError, match=r"source\.encoder_size: .*bare does not give the encoder counts per "
                                          r"revolution \(it has no configuration topic"):
        source(bare, context, resolution_m=0.1)
    with pytest.raises(ConfigError, match=r"source\.azimuth_samples: .*bare does not give the azimuths per revolution"):
        source(bare, context, resolution_m=0.1, encoder_size=ENCODER_SIZE)
    scans = list(source(bare, context, resolution_m=0.1, encoder_size=ENCODER_SIZE, azimuth_samples=AZIMUTHS,
                        max_scans=2))
    assert len(scans) == 2
    assert_scans(scans, Radar(radar.encoder, radar.time_ns, radar.counts, radar.revolutions[:2]), resolution_m=0.1)


def test_files_that_are_not_bags(tmp_path, context):
    radar = synthetic_radar()
    store = message_typestore(ros2=False)
    good = write_bag(tmp_path / "good.bag", {"/Navtech/FFTData": ROS1_FFT},
                     stream("/Navtech/FFTData", fft_messages(store, radar, ROS1_FFT, ros2=False), radar), ros2=False)
    assert len(list(source(good, context, resolution_m=0.1, encoder_size=ENCODER_SIZE, azimuth_samples=AZIMUTHS))) == 3
    data = good.read_bytes()
    (tmp_path / "truncated.bag").write_bytes(data[: len(data) // 2])
    (tmp_path / "garbage.bag").write_bytes(b"not a bag at all" * 8)
    (tmp_path / "folder").mkdir()
    for name, pattern in [("truncated.bag", "cannot read the bag: Bag index looks damaged"),
                          ("garbage.bag", "cannot read the bag: File magic is invalid"),
                          ("folder", "cannot read the bag: .*metadata")]:
        with pytest.raises(DataError, match=pattern) as info:
            source(tmp_path / name, context)
        assert str(info.value).startswith(str(tmp_path / name))
    ros2 = fft_bag(tmp_path / "ros2", radar)
    db3 = next(ros2.glob("*.db3"))
    db3.write_bytes(db3.read_bytes()[:4096])
    with pytest.raises(DataError, match=r"ros2: cannot read the bag: .*(malformed|missing tables)"):
        source(ros2, context)
    with pytest.raises(ConfigError, match=r"source\.path: .*absent\.bag does not exist"):
        source(tmp_path / "absent.bag", context)


def test_damaged_bags_are_data_errors_naming_the_bag(tmp_path, context):
    """Random bytes changed in a ROS 1 bag: rosbags' parsers assert, index and unpack what the
    file says (AssertionError, KeyError, UnicodeDecodeError, struct.error, OverflowError, ...);
    every one is a DataError naming the bag, or the scans still read."""
    radar = synthetic_radar(full=3)
    store = message_typestore(ros2=False)
    good = write_bag(tmp_path / "good.bag", {"/Navtech/FFTData": ROS1_FFT},
                     stream("/Navtech/FFTData", fft_messages(store, radar, ROS1_FFT, ros2=False), radar), ros2=False)
    data, rng = good.read_bytes(), np.random.default_rng(1)
    outcomes = {"read": 0, "data error": 0}
    for trial in range(150):
        damaged = bytearray(data)
        for at in rng.integers(0, len(data), 3):
            damaged[at] = rng.integers(0, 256)
        path = tmp_path / f"damaged{trial}.bag"
        path.write_bytes(bytes(damaged))
        try:
            list(source(path, context, resolution_m=0.1, encoder_size=ENCODER_SIZE, azimuth_samples=AZIMUTHS))
            outcomes["read"] += 1
        except DataError as exc:
            assert str(exc).startswith(str(path)), exc
            outcomes["data error"] += 1
        path.unlink()
    assert outcomes["data error"] > 50, outcomes


def test_a_message_that_cannot_be_deserialised_is_skipped_with_on_bad_scan_skip(tmp_path, context):
    radar = synthetic_radar(full=3)
    store = message_typestore(ros2=False)
    messages = stream("/Navtech/FFTData", fft_messages(store, radar, ROS1_FFT, ros2=False), radar)
    good = write_bag(tmp_path / "good.bag", {"/Navtech/FFTData": ROS1_FFT}, messages, ros2=False)
    data = good.read_bytes()
    # cut one message's bins field short: the 4-byte length of its uint8[] says more than follows
    marker = bytes(fft_messages(store, radar, ROS1_FFT, ros2=False)[9].data[:6])
    at = data.index(marker)
    damaged = data[:at - 4] + (10**6).to_bytes(4, "little") + data[at:]
    (tmp_path / "bad.bag").write_bytes(damaged)
    kw = dict(resolution_m=0.1, encoder_size=ENCODER_SIZE, azimuth_samples=AZIMUTHS)
    with pytest.raises(DataError, match="cannot decode a nav_ross/msg/FFTData"):
        list(source(tmp_path / "bad.bag", context, **kw))
    skipping = source(tmp_path / "bad.bag", context, on_bad_scan="skip", **kw)
    assert len(list(skipping)) == 2 and len(skipping.skipped_scans) == 1


def test_without_rosbags_the_source_is_unavailable_and_says_what_to_install():
    """In a fresh interpreter where ``import rosbags`` fails, the plugin registers
    ``radarmap.Unavailable`` in place of the source and imports nothing else of rosbags."""
    script = textwrap.dedent("""
        import sys
        sys.modules["rosbags"] = None                  # makes `import rosbags` raise ImportError
        import radarmap
        import radarmap_plugins.rosbag as plugin
        print(plugin.radarmap_sources() == [radarmap.Unavailable("rosbag", "rosbags", "ros")])
        print(sorted(name for name in sys.modules if name.startswith(("rosbags.", "radarmap_plugins.rosbag."))))
        try:
            radarmap.create("source", {"type": "rosbag", "path": "radar.bag"})
        except radarmap.MissingExtra as exc:
            print(exc)
        print(len(list(radarmap.create("source", {"type": "simulator", "n_scans": 1, "n_azimuths": 8}))))
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                            env={**os.environ, "RADARMAP_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [
        "True", "[]", "source.type: rosbag needs the optional package rosbags: pip install 'radarmap[ros]'", "1"]


def test_a_configuration_topic_without_a_message_is_said_so(tmp_path, context):
    """The error said the configuration message did not state the bin size: there was none."""
    store, radar = message_typestore(ros2=True), synthetic_radar()
    bag = write_bag(tmp_path / "bag", {"/fft": FFT, "/config": CONFIG},
                    stream("/fft", fft_messages(store, radar, FFT, ros2=True), radar), ros2=True)
    with pytest.raises(ConfigError, match=r"source\.resolution_m: .*bag does not give the range bin size in metres "
                                          r"\(its configuration topic '/config' holds no message\)"):
        source(bag, context)


def test_a_topic_of_two_message_types_is_named_with_both(tmp_path, context):
    """rosbags gives such a topic no type: the errors called it type None."""
    store, radar = message_typestore(ros2=False), synthetic_radar()
    path = tmp_path / "mixed.bag"
    with rosbag1.Writer(path) as writer:
        fft = writer.add_connection("/fft", ROS1_FFT, typestore=store)
        text = writer.add_connection("/fft", "std_msgs/msg/String", typestore=store)
        for _, ns, msg in stream("/fft", fft_messages(store, radar, ROS1_FFT, ros2=False), radar):
            writer.write(fft, ns, store.serialize_ros1(msg, ROS1_FFT))
        writer.write(text, int(radar.time_ns[3]) + 1,
                     store.serialize_ros1(store.types["std_msgs/msg/String"](data="x"), "std_msgs/msg/String"))
    geometry = {"resolution_m": 0.1, "encoder_size": ENCODER_SIZE, "azimuth_samples": AZIMUTHS}
    with pytest.raises(DataError, match=r"its topics: /fft \(nav_ross/msg/FFTData \+ std_msgs/msg/String\)"):
        source(path, context, **geometry)
    with pytest.raises(ConfigError, match=r"source\.topic: '/fft' in .*mixed\.bag carries messages of several types "
                                          r"\(nav_ross/msg/FFTData \+ std_msgs/msg/String\), which the rosbag source "
                                          r"does not read"):
        source(path, context, topic="/fft", **geometry)


def test_a_message_without_a_time_is_a_data_error(tmp_path, context):
    """A zero ntp_seconds fell back to a zero header stamp: every azimuth at 1970-01-01, the
    three revolutions at one time, and trajectory.tum kept one pose of three without a word."""
    store, radar = message_typestore(ros2=True), synthetic_radar()
    messages = fft_messages(store, radar, FFT, ros2=True)
    messages[0].ntp_seconds, messages[0].ntp_split_seconds = 0, 0          # its header stamp is 0 too
    bag = write_bag(tmp_path / "bag", {"/fft": FFT, "/config": CONFIG},
                    [("/config", 1, navtech_config(store))] + stream("/fft", messages, radar), ros2=True)
    with pytest.raises(DataError, match=r"topic '/fft', message 0: header\.stamp: is 0, and ntp_seconds is 0: the "
                                        r"message has no time"):
        list(source(bag, context))
    from radarmap_plugins.rosbag.decoding import FieldError, _ntp_us

    with pytest.raises(FieldError, match="ntp_seconds: is 0: the message has no time"):
        _ntp_us(0, 5)
