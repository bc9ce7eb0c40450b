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

Revolutions are assembled from the azimuth rows in bag order by the Navtech room's assembler in
strict mode (:mod:`radarmap_plugins.navtech.assembler`): a new revolution starts where the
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
import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from functools import cache
from typing import TYPE_CHECKING, Any, ClassVar

from radarmap import (
    BuildContext,
    ConfigError,
    DataError,
    Pose2D,
    RadarmapError,
    Scan,
    ScanSource,
    SourceParams,
    check_range,
)
from radarmap.formats import oxford
from radarmap_plugins.navtech.assembler import Revolution, RevolutionAssembler, RevolutionTally, RowFields
from radarmap_plugins.navtech.counts import EncoderCounts, HighPrecisionCounts, counts_to_power

from .decoding import CONFIGURATION_FORMATS, DATA_FORMATS, AzimuthRows, FieldError, Geometry
from .messages import IMAGE, message_typestore

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader


@cache
def _reading_errors() -> tuple[type[BaseException], ...]:
    # rosbags is imported when a bag is read, not when the plugins load
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Rosbag1Error
    from rosbags.rosbag2 import ReaderError as Rosbag2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return AnyReaderError, Rosbag1Error, Rosbag2Error, SerdeError, TypesysError, sqlite3.DatabaseError, OSError


def _topic_types(reader: Any) -> dict[str, str]:
    """Each topic's message type; ``A + B`` for a topic whose connections carry several (rosbags
    gives those no type), which the source does not read."""
    types: dict[str, set[str]] = {name: set() for name in reader.topics}
    for connection in reader.connections:
        types.setdefault(connection.topic, set()).add(connection.msgtype)
    return {name: " + ".join(sorted(found)) or "no type" for name, found in types.items()}


def _listing(topics: dict[str, str | None]) -> str:
    return ", ".join(f"{name} ({msgtype})" for name, msgtype in topics.items()) or "none"


#: What rosbags' readers raise on a damaged bag besides their own errors (its parsers assert,
#: index and unpack what the file says)
_DAMAGED_BAG_ERRORS = (AssertionError, KeyError, IndexError, ValueError, UnicodeDecodeError, struct.error,
                       OverflowError, MemoryError, EOFError)


@contextmanager
def _bag_errors(path: Path) -> Iterator[None]:
    try:
        yield
    except RadarmapError:
        raise
    except (*_reading_errors(), *_DAMAGED_BAG_ERRORS) as exc:
        what = str(exc) if isinstance(exc, _reading_errors()) else f"{type(exc).__name__}: {exc}"
        raise DataError(f"{path}: cannot read the bag: {what} (expected a ROS 1 .bag file, or a ROS 2 bag: a "
                        "folder with metadata.yaml, or its .db3 or .mcap file)") from exc


class RosbagSource(ScanSource):
    """Read Navtech radar revolutions from a ROS 1 ``.bag`` file or a ROS 2 bag.

    The data topic, the configuration topic and the geometry default to what the bag holds;
    see the module docstring for the message types and the revolution rule. The counters of
    dropped azimuths are reset on every iteration and reported by :meth:`report`.
    """

    name: ClassVar[str] = "rosbag"

    @dataclass(frozen=True, kw_only=True)
    class Params(HighPrecisionCounts, EncoderCounts, SourceParams):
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

        db_per_count_16bit_max: ClassVar[float] = 2.0 / 256

        path: Path
        topic: str | None = None
        config_topic: str | None = None
        resolution_m: float | None = None
        encoder_size: int | None = None
        azimuth_samples: int | None = None

        def __post_init__(self) -> None:
            super().__post_init__()
            if self.resolution_m is not None:
                check_range("resolution_m", self.resolution_m, low=0.0, low_open=True)
            if self.azimuth_samples is not None:
                check_range("azimuth_samples", self.azimuth_samples, low=1, high=65536)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        super().__init__(params, context=context)
        self.tally = RevolutionTally()
        if not params.path.exists():
            raise ConfigError(f"source.path: {params.path} does not exist; expected a ROS 1 .bag file or a "
                              "ROS 2 bag folder")
        self._typestore = message_typestore(ros2=params.path.suffix != ".bag")
        with self._open() as reader:
            topics = _topic_types(reader)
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
        return self.tally.azimuths_missing_dropped

    @contextmanager
    def _open(self) -> Iterator[AnyReader]:
        from rosbags.highlevel import AnyReader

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
                what = (f"carries messages of several types ({topics[topic]})" if " + " in topics[topic]
                        else f"has type {topics[topic]}")
                raise ConfigError(f"source.topic: {topic!r} in {path} {what}, which the rosbag source does not read; "
                                  f"it reads a topic of one of {', '.join(DATA_FORMATS)}")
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
            except (*_reading_errors(), *_DAMAGED_BAG_ERRORS) as exc:
                error = DataError(f"{self._where(topic, index)}: cannot decode a {msgtype}: {type(exc).__name__}: "
                                  f"{exc}")
                if topic == self.topic and self.params.on_bad_scan == "skip":
                    self.skipped_scans.append(str(error))   # its revolution then lacks an azimuth
                    continue
                raise error from exc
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
        if self.config_topic is None:
            found = f"it has no configuration topic ({', '.join(CONFIGURATION_FORMATS)})"
        elif self._config_index is None:
            found = f"its configuration topic {self.config_topic!r} holds no message"
        else:
            found = f"its configuration message on {self.config_topic!r} does not state it"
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

    def _assembler(self) -> RevolutionAssembler:
        """A strict assembler for the data topic: its errors name the bag, topic, message and field."""
        fmt = self.format
        skip = self.params.on_bad_scan == "skip"
        return RevolutionAssembler(
            self.geometry.azimuth_samples, self.geometry.encoder_size, strict=True,
            where=lambda message, row: self._where(self.topic, message, row),
            fields=RowFields(fmt.encoder_field, fmt.time_field, fmt.bins_field),
            on_error=(lambda error: self.skipped_scans.append(str(error))) if skip else None)

    def _revolutions(self, reader: AnyReader, assembler: RevolutionAssembler) -> Iterator[Revolution]:
        """The complete revolutions of the data topic, in bag order."""
        for message, rows in self._batches(reader):
            yield from assembler.add_message(message, rows.encoder, rows.timestamps_us, rows.counts, rows.valid)
        if (last := assembler.finish()) is not None:
            yield last

    def _scans(self) -> Iterator[Scan]:
        p, geometry = self.params, self.geometry
        assembler = self._assembler()
        self.tally = assembler.tally
        n_yielded = 0
        with self._open() as reader:
            for revolution in self._revolutions(reader, assembler):
                yield Scan(
                    power=counts_to_power(revolution.counts, p.db_per_count, p.db_per_count_16bit),
                    azimuths_rad=oxford.encoder_to_azimuth(revolution.encoders, geometry.encoder_size),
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
                                f"revolution; {tally.revolutions_dropped} revolutions (the first from message "
                                f"{first} to {last}) lack {tally.azimuths_missing_dropped} azimuths in all, of "
                                f"{tally.azimuth_samples} each (is azimuth_samples right?)")
            raise DataError(f"{p.path}: topic {self.topic!r} holds no complete revolution (the first and last "
                            "revolutions of a recording are discarded when incomplete)")

    def describe(self) -> str:
        return f"rosbag: {self.params.path} topic {self.topic} ({self.msgtype})"

    def report(self) -> dict[str, object]:
        """The topics and geometry used, and what the revolution assembly dropped."""
        return {"topic": self.topic, "msgtype": self.msgtype, "config_topic": self.config_topic,
                **vars(self.geometry), "azimuth_samples": self.tally.azimuth_samples or self.geometry.azimuth_samples,
                "missing_azimuths": self.tally.azimuths_missing_dropped,
                "dropped_revolutions": self.tally.revolutions_dropped,
                "discarded_partial_revolutions": self.tally.partial_revolutions}
