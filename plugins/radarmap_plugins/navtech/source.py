"""The ``navtech`` source: a live Navtech radar over TCP, with the Colossus protocol."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import ClassVar, Literal

from radarmap import BuildContext, DataError, Pose2D, Scan, ScanSource, SourceParams, check_range
from radarmap.formats import oxford

from . import codec
from .assembler import Revolution, RevolutionAssembler
from .codec import MessageType, ProtocolError, RadarConfiguration
from .counts import HighPrecisionCounts, counts_to_power

_RECEIVE_BYTES = 65536
_MAX_BACKOFF_S = 8.0
_STOP_WAIT_S = 0.5


class ConnectionLost(Exception):
    """The radar closed the connection, or it failed; the session must be reopened."""


class RadarStalled(Exception):
    """The radar sent no FFT data within the read timeout."""


class NavtechSource(ScanSource):
    """Map from a Navtech radar streaming over TCP (Colossus protocol, navtech-protocol.md).

    On connection the radar sends its configuration; the source then starts the stream
    (``start``: non-contour, message 140, falling back to 21 when no data follows within
    ``start_fallback_s``), assembles the per-azimuth FFT messages into revolutions and yields
    each complete one as a scan: rows placed by their encoder count, counts converted to linear
    power at ``db_per_count`` (8-bit) or ``db_per_count_16bit``, every azimuth stamped with the
    radar's time. A revolution missing more than ``max_missing_azimuths`` azimuths, the first
    one joined mid-rotation and one cut by a lost connection are dropped and counted, never
    passed on.

    A lost connection, and a stall (no FFT data for ``read_timeout_s``), are retried
    ``reconnect_attempts`` times with a doubling backoff from ``backoff_s``; bytes that break the
    framing are skipped up to the next signature. At the end of the run, or on Ctrl-C, the
    source sends stop (22) and closes the connection.

    Poses are the identity (the radar knows nothing of its motion); azimuths follow the
    Oxford convention for Navtech encoders (clockwise from above, so negated, z up).
    """

    name: ClassVar[str] = "navtech"
    #: a resumed run takes the radar's scans from now on, it does not fast-forward through them
    live: ClassVar[bool] = True

    @dataclass(frozen=True, kw_only=True)
    class Params(HighPrecisionCounts, SourceParams):
        """
        Attributes
        ----------
        host : str
        port : int
        start : "non_contour" or "contour"
            Start with message 140 (the full range whatever contour the radar holds) or 21.
        start_fallback_s : float
            After 140, send 21 if no FFT data has come within this time.
        connect_timeout_s, read_timeout_s : float
            TCP connection timeout; longest wait for the configuration and for FFT data.
        reconnect_attempts : int
            Consecutive failed reconnections before the run stops with an error.
        backoff_s : float
            Wait before the first reconnection, doubled after each failure up to 8 s.
        max_missing_azimuths : int
            A revolution with more azimuths missing is dropped.
        db_per_count, db_per_count_16bit : float
            Scale of 8-bit bins (type 30) and 16-bit bins (type 31); the latter's scale is not
            documented by Navtech (navtech-protocol.md 12.3), so it is a guess to be checked.
        bins_big_endian : bool
            Byte order of 16-bit bins (unconfirmed, 12.2).
        resolution_m : float or None
            Range bin size; None takes the radar's configuration.
        max_payload_bytes : int
            Longest message accepted; a longer declared length is rejected, never allocated.
        """

        host: str = "127.0.0.1"
        port: int = codec.DEFAULT_PORT
        start: Literal["non_contour", "contour"] = "non_contour"
        start_fallback_s: float = 2.0
        connect_timeout_s: float = 5.0
        read_timeout_s: float = 5.0
        reconnect_attempts: int = 5
        backoff_s: float = 0.5
        max_missing_azimuths: int = 0
        bins_big_endian: bool = True
        resolution_m: float | None = None
        max_payload_bytes: int = codec.MAX_PAYLOAD_BYTES

        def __post_init__(self) -> None:
            super().__post_init__()
            if not isinstance(self.host, str) or not self.host:
                raise ValueError("host: expected a host name or address")
            check_range("port", self.port, low=1, high=65535)
            for name in ("start_fallback_s", "connect_timeout_s", "read_timeout_s"):
                check_range(name, getattr(self, name), low=0.0, high=3600.0, low_open=True)
            check_range("reconnect_attempts", self.reconnect_attempts, low=0, high=1000)
            check_range("backoff_s", self.backoff_s, low=0.0, high=60.0)
            check_range("max_missing_azimuths", self.max_missing_azimuths, low=0, high=65535)
            if self.resolution_m is not None:
                check_range("resolution_m", self.resolution_m, low=0.0, low_open=True)
            check_range("max_payload_bytes", self.max_payload_bytes, low=1024, high=64 * 1024 * 1024)

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        super().__init__(params, context=context)
        self.address = f"{params.host}:{params.port}"
        self._session: _Session | None = None
        self.configuration: RadarConfiguration | None = None
        self.reconnections = 0
        self.stalls = 0
        self.bytes_skipped = 0
        self.messages_lost = 0
        self.bad_messages = 0
        self.started_with: int | None = None
        self._assembler: RevolutionAssembler | None = None
        self._description: str | None = None

    def describe(self) -> str:
        """Connect (if not yet) and say which radar answered, with its configuration."""
        if self._description is None:
            if self._session is None:
                self._session = self._open()
            c = self.configuration
            self._description = self._summary(c)
        return self._description

    def _summary(self, c: RadarConfiguration) -> str:
        bits = 8 * c.data_width_bytes
        return (f"navtech radar at {self.address}: {c.azimuth_samples} azimuths x {c.range_in_bins} bins "
                f"of {c.bin_size_m:.4f} m ({c.range_in_bins * c.bin_size_m:.0f} m), {c.rotation_hz:g} Hz, "
                f"{bits}-bit, encoder {c.encoder_size}")

    def report(self) -> dict:
        tally = None if self._assembler is None else self._assembler.tally
        return {
            "radar": self.address,
            "configuration": None if self.configuration is None else {
                "azimuth_samples": self.configuration.azimuth_samples,
                "bin_size_m": self._bin_size_m,
                "range_in_bins": self.configuration.range_in_bins,
                "encoder_size": self.configuration.encoder_size,
                "rotation_hz": self.configuration.rotation_hz,
                "data_width_bytes": self.configuration.data_width_bytes},
            "start_message": self.started_with,
            "reconnections": self.reconnections,
            "stalls": self.stalls,
            "revolutions_dropped": 0 if tally is None else tally.revolutions_dropped + tally.partial_revolutions,
            "azimuths_missing": 0 if tally is None else tally.azimuths_missing,
            "duplicate_rows": 0 if tally is None else tally.duplicate_rows,
            "messages_lost": self.messages_lost,
            "bad_messages": self.bad_messages,
            "bytes_skipped": self.bytes_skipped,
        }

    def close(self) -> None:
        if self._session is not None:
            self._session.stop()
            self._session = None

    # --- the session loop -------------------------------------------------------------------

    def _open(self) -> _Session:
        p = self.params
        session = _Session(p, self.address)
        try:
            session.connect()
            config = session.wait_for_configuration()
        except BaseException:
            session.close()
            raise
        self._adopt(config)
        return session

    def _adopt(self, config: RadarConfiguration) -> None:
        if config.azimuth_samples == 0 or config.range_in_bins == 0:
            raise DataError(f"navtech {self.address}: configuration message: {config.azimuth_samples} azimuths x "
                            f"{config.range_in_bins} bins; expected both above 0")
        previous = self.configuration
        geometry = (config.azimuth_samples, config.encoder_size, config.range_in_bins, config.data_width_bytes)
        if previous is not None and self._assembler is not None and geometry != (
                previous.azimuth_samples, previous.encoder_size, previous.range_in_bins, previous.data_width_bytes):
            # a revolution begun under the old geometry cannot be finished under the new one
            self._assembler.reconfigure(config.azimuth_samples, config.encoder_size)
        self.configuration = config
        self._bin_size_m = codec.float32_decimal(config.bin_size_m)
        if self._assembler is None:
            self._assembler = RevolutionAssembler(config.azimuth_samples, config.encoder_size,
                                                  max_missing=self.params.max_missing_azimuths)

    def _scans(self) -> Iterator[Scan]:
        p = self.params
        if self._session is None:
            self._session = self._open()
        failures = 0                     # consecutive sessions that ended without FFT data
        try:
            while True:
                session = self._session
                try:
                    yield from self._stream(session)
                except ConnectionLost as exc:
                    reason = f"connection lost ({exc})"
                except RadarStalled as exc:
                    self.stalls += 1
                    reason = str(exc)
                self._assembler.abandon()
                self._account(session)
                session.close()
                self._session = None
                if session.rows_received:
                    failures = 0
                while self._session is None:
                    failures += 1
                    if failures > p.reconnect_attempts:
                        raise DataError(f"navtech {self.address}: {reason}; gave up after {p.reconnect_attempts} "
                                        "reconnections without FFT data")
                    time.sleep(min(p.backoff_s * 2 ** (failures - 1), _MAX_BACKOFF_S))
                    try:
                        self._session = self._open()
                    except DataError as exc:
                        reason = str(exc).removeprefix(f"navtech {self.address}: ")
                        continue
                    self.reconnections += 1
        finally:
            if self._session is not None:
                self._account(self._session)
            self.close()

    def _account(self, session: _Session) -> None:
        self.bytes_skipped += session.parser.bytes_skipped
        session.parser.bytes_skipped = 0
        self.messages_lost += session.messages_lost
        self.bad_messages += session.bad_headers
        session.messages_lost = session.bad_headers = 0

    def _stream(self, session: _Session) -> Iterator[Scan]:
        p = self.params
        start = MessageType.START_NON_CONTOUR_FFT_DATA if p.start == "non_contour" else MessageType.START_FFT_DATA
        session.send(start)
        self.started_with = int(start)
        fallback_at = time.monotonic() + p.start_fallback_s if start != MessageType.START_FFT_DATA else None
        for message in session.messages(fallback_at=fallback_at):
            kind = message.message_type
            if kind == MessageType.CONFIGURATION:
                self._adopt(session.decode_configuration(message))
                session.send(self.started_with)          # as the SDK does after a new configuration
            elif kind in (MessageType.FFT_DATA, MessageType.HIGH_PRECISION_FFT_DATA):
                revolution = self._row(session, message)
                if revolution is not None:
                    yield self._scan(revolution)
            elif kind == _FALLBACK:
                session.send(MessageType.START_FFT_DATA)
                self.started_with = int(MessageType.START_FFT_DATA)

    def _row(self, session: _Session, message: codec.Message) -> Revolution | None:
        config = self.configuration
        high = message.message_type == MessageType.HIGH_PRECISION_FFT_DATA
        try:
            row = codec.decode_fft(message.payload, high_precision=high, bins_big_endian=self.params.bins_big_endian)
        except ProtocolError:
            self.bad_messages += 1
            return None
        if (row.bins.size != config.range_in_bins or row.azimuth >= config.encoder_size
                or codec.SIGNATURE in message.payload):
            # contoured data (fewer bins), or a message cut short whose declared length swallowed
            # the start of the next one (its signature inside the payload): not a row
            self.bad_messages += 1
            return None
        session.count_sweep(row.sweep_counter)
        session.rows_received += 1
        return self._assembler.add(row.azimuth, row.timestamp_ns // 1000, row.bins)

    def _scan(self, revolution: Revolution) -> Scan:
        p, config = self.params, self.configuration
        index = self.n_scans_yielded
        return Scan(power=counts_to_power(revolution.counts, p.db_per_count, p.db_per_count_16bit),
                    azimuths_rad=oxford.encoder_to_azimuth(revolution.encoders, config.encoder_size),
                    resolution_m=p.resolution_m if p.resolution_m is not None else self._bin_size_m,
                    timestamp_us=int(revolution.timestamps_us[0]),
                    pose=Pose2D(),
                    azimuth_timestamps_us=revolution.timestamps_us,
                    index=index,
                    label=f"navtech {self.address} revolution {index}")


#: pseudo message type the session yields when the start fallback is due
_FALLBACK = -1


class _Session:
    """One TCP connection to the radar: framing, timeouts, and the sweep counter."""

    def __init__(self, params: NavtechSource.Params, address: str) -> None:
        self.params = params
        self.address = address
        self.parser = codec.MessageParser(params.max_payload_bytes)
        self.sock: socket.socket | None = None
        self.messages_lost = 0
        self.rows_received = 0
        self.bad_headers = 0             # oversized lengths and type 0, skipped by resynchronising
        self._last_sweep: int | None = None
        self._pending: list[codec.Message] = []

    def connect(self) -> None:
        p = self.params
        try:
            self.sock = socket.create_connection((p.host, p.port), timeout=p.connect_timeout_s)
        except OSError as exc:
            raise DataError(f"navtech {self.address}: cannot connect ({exc.strerror or exc})") from None
        self.sock.settimeout(min(p.read_timeout_s, 0.5))

    def send(self, message_type: int) -> None:
        try:
            self.sock.sendall(codec.encode_message(message_type))
        except OSError as exc:
            raise ConnectionLost(f"sending message {message_type}: {exc}") from None

    def wait_for_configuration(self) -> RadarConfiguration:
        """The configuration the radar sends on connection; asked for once if it is late."""
        p = self.params
        deadline = time.monotonic() + p.read_timeout_s
        asked = False
        try:
            while True:
                for message in self._drain():
                    if message.message_type == MessageType.CONFIGURATION:
                        return self.decode_configuration(message)
                now = time.monotonic()
                if now >= deadline:
                    raise DataError(f"navtech {self.address}: no configuration message within "
                                    f"{p.read_timeout_s:g} s of connecting (is it a Navtech radar?)")
                if not asked and now >= deadline - p.read_timeout_s / 2:
                    self.send(MessageType.CONFIGURATION_REQUEST)
                    asked = True
                self._receive()
        except ConnectionLost as exc:
            raise DataError(f"navtech {self.address}: connection lost before the configuration ({exc})") from None

    def decode_configuration(self, message: codec.Message) -> RadarConfiguration:
        try:
            return codec.decode_configuration(message.payload)
        except ProtocolError as exc:
            raise DataError(f"navtech {self.address}: configuration message: {exc}") from None

    def messages(self, *, fallback_at: float | None) -> Iterator[codec.Message]:
        """Every message from now on; raises ConnectionLost or RadarStalled."""
        p = self.params
        data_deadline = time.monotonic() + p.read_timeout_s
        while True:
            for message in self._drain():
                if message.message_type in (MessageType.FFT_DATA, MessageType.HIGH_PRECISION_FFT_DATA):
                    data_deadline = time.monotonic() + p.read_timeout_s
                    fallback_at = None
                yield message
            now = time.monotonic()
            if fallback_at is not None and now >= fallback_at:
                fallback_at = None
                data_deadline = now + p.read_timeout_s
                yield codec.Message(_FALLBACK, 0, b"")
            if now >= data_deadline:
                raise RadarStalled(f"no FFT data for {p.read_timeout_s:g} s (the radar stalled or stopped streaming)")
            self._receive()

    def count_sweep(self, counter: int) -> None:
        if self._last_sweep is not None:
            self.messages_lost += (counter - self._last_sweep - 1) % 65536
        self._last_sweep = counter

    def _drain(self) -> list[codec.Message]:
        return list(self.parser.messages(on_error=self._on_bad_header))

    def _on_bad_header(self, exc: ProtocolError) -> None:
        self.bad_headers += 1

    def _receive(self) -> None:
        try:
            data = self.sock.recv(_RECEIVE_BYTES)
        except TimeoutError:
            return
        except OSError as exc:
            raise ConnectionLost(str(exc.strerror or exc)) from None
        if not data:
            raise ConnectionLost("the radar closed the connection")
        self.parser.feed(data)

    def stop(self) -> None:
        """Send stop, then close once the radar has closed its side (or after a short wait).

        Closing at once, with FFT data still unread, would reset the connection and could
        discard the stop message before the radar reads it.
        """
        if self.sock is None:
            return
        try:
            self.sock.sendall(codec.encode_message(MessageType.STOP_FFT_DATA))
            self.sock.shutdown(socket.SHUT_WR)
            self.sock.settimeout(0.1)
            deadline = time.monotonic() + _STOP_WAIT_S
            while time.monotonic() < deadline and self.sock.recv(_RECEIVE_BYTES):
                pass
        except OSError:
            pass
        self.close()

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
