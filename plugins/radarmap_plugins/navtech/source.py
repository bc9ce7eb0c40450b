"""The ``navtech`` source: a live Navtech radar over TCP, with the Colossus protocol."""

from __future__ import annotations

import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import closing
from dataclasses import dataclass
from typing import ClassVar, Literal

from radarmap import (
    BuildContext,
    DataError,
    ParameterError,
    Pose2D,
    Scan,
    ScanSource,
    SourceParams,
    check_range,
)
from radarmap.formats import oxford

from . import codec
from .assembler import Revolution, RevolutionAssembler
from .codec import MessageType, ProtocolError, RadarConfiguration
from .counts import HighPrecisionCounts, counts_to_power

_RECEIVE_BYTES = 65536
_MAX_BACKOFF_S = 8.0
_STOP_WAIT_S = 0.5
#: the pipeline's wait for a revolution wakes this often, so that Ctrl-C is taken at once
_GET_POLL_S = 0.2
#: the most revolutions ``queue_revolutions`` may hold (each at most ``max_revolution_bytes``)
MAX_QUEUE_REVOLUTIONS = 64
#: a connection attempt is made in slices this long, so that a halt is taken between them
_CONNECT_SLICE_S = 0.5
WHEN_BEHIND = ("drop_oldest", "block")


class ConnectionLost(Exception):
    """The radar closed the connection, or it failed; the session must be reopened."""


class RadarStalled(Exception):
    """The radar sent no FFT data within the read timeout."""


class _Halted(Exception):
    """The consumer has stopped: the reader thread ends, quietly."""


@dataclass(frozen=True)
class Arrival:
    """A complete revolution, when the source had it, and the configuration it came under.

    Attributes
    ----------
    revolution : Revolution
    received_monotonic_s : float
        ``time.monotonic()`` when its last azimuth arrived.
    encoder_size : int
        Encoder counts per turn.
    bin_size_m : float
        The radar's range bin size.
    """

    revolution: Revolution
    received_monotonic_s: float
    encoder_size: int
    bin_size_m: float


class RevolutionQueue:
    """The bounded queue of complete revolutions between the socket reader and the pipeline.

    One thread puts (the reader), one gets (the pipeline). When the queue is full,
    ``when_behind`` decides: ``drop_oldest`` drops the oldest queued item and counts it in
    :attr:`dropped`, so that the queue always holds the newest ones; ``block`` makes
    :meth:`put` wait for room, losing nothing.

    Parameters
    ----------
    capacity : int
        Items the queue holds at most, at least 1.
    when_behind : "drop_oldest" or "block"

    Attributes
    ----------
    dropped : int
        Items dropped to make room (``drop_oldest``).
    peak : int
        The most items the queue has held at once.
    """

    def __init__(self, capacity: int, when_behind: str = "drop_oldest") -> None:
        if capacity < 1:
            raise ValueError(f"capacity: must be at least 1, got {capacity}")
        if when_behind not in WHEN_BEHIND:
            raise ValueError(f"when_behind: expected one of {', '.join(WHEN_BEHIND)}, got {when_behind!r}")
        self.capacity = capacity
        self.when_behind = when_behind
        self.dropped = 0
        self.peak = 0
        self._items: deque = deque()
        self._changed = threading.Condition()
        self._finished = False
        self._stopped = False
        self._error: BaseException | None = None

    def __len__(self) -> int:
        return len(self._items)

    def put(self, item: object) -> bool:
        """Queue ``item`` (the producer's side); False if the consumer has stopped.

        With ``block``, waits while the queue is full; with ``drop_oldest``, never waits.
        """
        with self._changed:
            while len(self._items) >= self.capacity and not self._stopped:
                if self.when_behind == "drop_oldest":
                    self._items.popleft()
                    self.dropped += 1
                else:
                    self._changed.wait()
            if self._stopped:
                return False
            self._items.append(item)
            self.peak = max(self.peak, len(self._items))
            self._changed.notify_all()
            return True

    def finish(self, error: BaseException | None = None) -> None:
        """The producer has ended; ``error`` is raised by :meth:`get` once the queue is empty."""
        with self._changed:
            self._finished = True
            self._error = error
            self._changed.notify_all()

    def get(self) -> object | None:
        """The oldest item, waiting for one; None once the producer has finished.

        Raises
        ------
        BaseException
            The error the producer finished with, after the items queued before it.
        """
        with self._changed:
            while not self._items and not self._finished:
                # a wait without timeout is not woken by a signal another thread received: Ctrl-C
                # would then wait for the next revolution, or forever if the radar has stopped
                self._changed.wait(_GET_POLL_S)
            if self._items:
                item = self._items.popleft()
                self._changed.notify_all()
                return item
            if self._error is not None:
                raise self._error
            return None

    def stop(self) -> None:
        """The consumer's side: take no more items, and wake a producer waiting for room."""
        with self._changed:
            self._stopped = True
            self._items.clear()
            self._changed.notify_all()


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

    A reader thread, started when iteration starts, reads the socket all the time into a
    queue of at most ``queue_revolutions`` complete revolutions, so the radar's stream never
    waits for the pipeline. When the pipeline is slower than the radar, ``when_behind:
    drop_oldest`` drops the oldest queued revolution (counted in ``revolutions_dropped_behind``)
    and the map keeps up with the newest ones; ``block`` stops reading until there is room
    (nothing lost: for replaying a log through the emulator). Each scan carries the monotonic
    time its last azimuth arrived (``received_monotonic_s``), from which the pipeline measures
    its latency.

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
        max_revolution_bytes : int
            Largest revolution accepted (azimuths x bins x bytes per bin, as the configuration
            declares them; a Navtech CIR radar's is 400 x 3768 x 1, 1.5 MB); a configuration
            declaring more is rejected before anything is allocated for it.
        queue_revolutions : int
            Complete revolutions the reader thread keeps for the pipeline, 1 to 64.
        when_behind : "drop_oldest" or "block"
            With the queue full: drop its oldest revolution (a live radar), or stop reading
            until there is room (a log replayed through the emulator, without loss).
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
        max_revolution_bytes: int = 32 * 2**20
        queue_revolutions: int = 2
        when_behind: Literal["drop_oldest", "block"] = "drop_oldest"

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
            check_range("max_revolution_bytes", self.max_revolution_bytes, low=2**20, high=2**30)
            check_range("queue_revolutions", self.queue_revolutions, low=1, high=MAX_QUEUE_REVOLUTIONS)
            if self.when_behind not in WHEN_BEHIND:
                raise ParameterError("when_behind", f"expected one of {', '.join(WHEN_BEHIND)}, "
                                     f"got {self.when_behind!r}")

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
        #: why the last message that was not taken was refused
        self.last_refusal: str | None = None
        self.started_with: int | None = None
        self._assembler: RevolutionAssembler | None = None
        self._description: str | None = None
        self._halt = threading.Event()
        self._queue: RevolutionQueue | None = None
        self._reader: threading.Thread | None = None
        self._dropped_behind = 0          # by the queues of earlier iterations
        self._queue_peak = 0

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
            "revolutions_dropped_behind": self.revolutions_dropped_behind,
            "queue_peak_revolutions": max(self._queue_peak, 0 if self._queue is None else self._queue.peak),
            "azimuths_missing": 0 if tally is None else tally.azimuths_missing,
            "duplicate_rows": 0 if tally is None else tally.duplicate_rows,
            "messages_lost": self.messages_lost,
            "bad_messages": self.bad_messages,
            "bytes_skipped": self.bytes_skipped,
        }

    @property
    def revolutions_dropped_behind(self) -> int:
        """Complete revolutions dropped because the pipeline was behind (``drop_oldest``)."""
        return self._dropped_behind + (0 if self._queue is None else self._queue.dropped)

    def close(self) -> None:
        """Stop and join the reader thread, then send stop (22) and close the connection.

        The revolution in progress is dropped, uncounted: a later iteration starts afresh."""
        self._stop_reader()
        if self._assembler is not None:
            self._assembler.abandon(counted=False)
        if self._session is not None:
            self._session.stop()
            self._session = None

    # --- the reader thread ------------------------------------------------------------------

    def _scans(self) -> Iterator[Scan]:
        if self._session is None:
            self._session = self._open()
        queue = self._start_reader()
        try:
            while (arrival := queue.get()) is not None:
                yield self._scan(arrival)
        finally:
            self.close()

    def _start_reader(self) -> RevolutionQueue:
        self._halt.clear()
        self._queue = RevolutionQueue(self.params.queue_revolutions, self.params.when_behind)
        self._reader = threading.Thread(target=self._read, args=(self._queue,), daemon=True,
                                        name=f"navtech-reader {self.address}")
        self._reader.start()
        return self._queue

    def _stop_reader(self) -> None:
        if self._reader is None:
            return
        self._halt.set()
        self._queue.stop()
        self._reader.join()
        self._reader = None
        self._halt.clear()
        self._dropped_behind += self._queue.dropped
        self._queue_peak = max(self._queue_peak, self._queue.peak)
        self._queue = None

    def _read(self, queue: RevolutionQueue) -> None:
        """The reader thread: every complete revolution into ``queue``, then the error, if any."""
        error = None
        try:
            with closing(self._revolutions()) as revolutions:
                for arrival in revolutions:
                    if not queue.put(arrival):
                        break
        except _Halted:
            pass
        except BaseException as exc:  # noqa: BLE001 - raised again by the consumer, as it was here
            error = exc
        finally:
            queue.finish(error)

    # --- the session loop -------------------------------------------------------------------

    def _open(self) -> _Session:
        p = self.params
        session = _Session(p, self.address, self._halt)
        try:
            session.connect()
            self._adopt(session.wait_for_configuration())
        except BaseException:
            session.close()
            raise
        return session

    def _adopt(self, config: RadarConfiguration) -> None:
        if config.azimuth_samples == 0 or config.range_in_bins == 0:
            raise DataError(f"navtech {self.address}: configuration message: {config.azimuth_samples} azimuths x "
                            f"{config.range_in_bins} bins; expected both above 0")
        size = config.azimuth_samples * config.range_in_bins * config.data_width_bytes
        if size > self.params.max_revolution_bytes:
            raise DataError(f"navtech {self.address}: configuration message: azimuth_samples {config.azimuth_samples}"
                            f" x range_in_bins {config.range_in_bins} x data_width {config.data_width_bytes} bytes "
                            f"is {size} bytes a revolution; expected at most max_revolution_bytes "
                            f"({self.params.max_revolution_bytes})")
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

    def _revolutions(self) -> Iterator[Arrival]:
        """Every complete revolution, reconnecting as the parameters say (in the reader thread)."""
        p = self.params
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
                # the revolution begun is dropped, and the next session's first row says the
                # bins' width again (a stray row of the other width may have said it wrong)
                self._assembler.reconfigure(self.configuration.azimuth_samples, self.configuration.encoder_size)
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
                    if self._halt.wait(min(p.backoff_s * 2 ** (failures - 1), _MAX_BACKOFF_S)):
                        raise _Halted
                    try:
                        self._session = self._open()
                    except DataError as exc:
                        reason = str(exc).removeprefix(f"navtech {self.address}: ")
                        continue
                    self.reconnections += 1
        finally:
            if self._session is not None:
                self._account(self._session)

    def _account(self, session: _Session) -> None:
        self.bytes_skipped += session.parser.bytes_skipped
        session.parser.bytes_skipped = 0
        self.messages_lost += session.messages_lost
        self.bad_messages += session.bad_headers
        session.messages_lost = session.bad_headers = 0

    def _stream(self, session: _Session) -> Iterator[Arrival]:
        p = self.params
        start = MessageType.START_NON_CONTOUR_FFT_DATA if p.start == "non_contour" else MessageType.START_FFT_DATA
        session.send(start)
        self.started_with = int(start)
        fallback_at = time.monotonic() + p.start_fallback_s if start != MessageType.START_FFT_DATA else None
        self.last_refusal = refused_configuration = None

        def refusal() -> str | None:
            if refused_configuration is None or refused_configuration == self.last_refusal:
                return self.last_refusal
            return f"{self.last_refusal}; before them, a {refused_configuration}"

        for message in session.messages(fallback_at=fallback_at, refusal=refusal):
            kind = message.message_type
            if codec.SIGNATURE in message.payload:
                # a message cut short, whose declared length swallowed the start of the next one
                self._refuse(f"message type {kind}: the next message's signature inside its payload")
            elif kind == MessageType.CONFIGURATION:
                try:
                    self._adopt(session.decode_configuration(message))
                except DataError as exc:
                    # the configuration in force stays; rows that do not fit it are refused
                    self._refuse(str(exc).removeprefix(f"navtech {self.address}: "))
                    refused_configuration = self.last_refusal
                    continue
                session.send(self.started_with)          # as the SDK does after a new configuration
            elif kind in (MessageType.FFT_DATA, MessageType.HIGH_PRECISION_FFT_DATA):
                revolution = self._row(session, message)
                if revolution is not None:
                    yield Arrival(revolution, time.monotonic(), self.configuration.encoder_size, self._bin_size_m)
            elif kind == _FALLBACK:
                session.send(MessageType.START_FFT_DATA)
                self.started_with = int(MessageType.START_FFT_DATA)

    def _row(self, session: _Session, message: codec.Message) -> Revolution | None:
        config = self.configuration
        high = message.message_type == MessageType.HIGH_PRECISION_FFT_DATA
        try:
            row = codec.decode_fft(message.payload, high_precision=high, bins_big_endian=self.params.bins_big_endian)
        except ProtocolError as exc:
            self._refuse(f"FFT message: {exc}")
            return None
        session.count_sweep(row.sweep_counter)         # it arrived, whether it fits or not
        if row.bins.size != config.range_in_bins:
            # contoured data (fewer bins): not a row of this configuration
            self._refuse(f"FFT rows have {row.bins.size} bins, the configuration says {config.range_in_bins}")
        elif row.azimuth >= config.encoder_size:
            self._refuse(f"FFT row at encoder count {row.azimuth}, the configuration's encoder size is "
                         f"{config.encoder_size}")
        else:
            # 8 or 16 bits: the first row says which (navtech-protocol.md 6: a client handles both,
            # whatever the configuration's data width); a row of the other width is refused
            try:
                revolution = self._assembler.add(row.azimuth, row.timestamp_ns // 1000, row.bins)
            except DataError as exc:
                self._refuse(f"FFT message type {message.message_type}: {exc}")
                return None
            session.rows_received += 1
            return revolution
        return None

    def _refuse(self, reason: str) -> None:
        self.bad_messages += 1
        self.last_refusal = reason

    def _scan(self, arrival: Arrival) -> Scan:
        p, revolution = self.params, arrival.revolution
        index = self.n_scans_yielded
        try:
            power = counts_to_power(revolution.counts, p.db_per_count, p.db_per_count_16bit)
        except DataError as exc:
            raise DataError(f"navtech {self.address} revolution {index}: {exc}") from None
        return Scan(power=power,
                    azimuths_rad=oxford.encoder_to_azimuth(revolution.encoders, arrival.encoder_size),
                    resolution_m=p.resolution_m if p.resolution_m is not None else arrival.bin_size_m,
                    timestamp_us=int(revolution.timestamps_us[0]),
                    pose=Pose2D(),
                    azimuth_timestamps_us=revolution.timestamps_us,
                    index=index,
                    label=f"navtech {self.address} revolution {index}",
                    received_monotonic_s=arrival.received_monotonic_s)


def _connect_any(addresses: list[tuple], timeout_s: float) -> socket.socket:
    """A socket connected to the first of ``addresses`` (``getaddrinfo``'s) that takes the
    connection, each given an equal share of ``timeout_s`` (so that the attempt ends within it).
    Where none does: TimeoutError if one timed out (the caller tries again), else the first
    address's error."""
    share_s = max(timeout_s / len(addresses), 1e-3)
    first: OSError | None = None
    timed_out = False
    for family, kind, protocol, _, address in addresses:
        sock = socket.socket(family, kind, protocol)
        try:
            sock.settimeout(share_s)
            sock.connect(address)
            return sock
        except TimeoutError:
            sock.close()
            timed_out = True
        except OSError as exc:
            sock.close()
            first = first or exc
    if timed_out or first is None:
        raise TimeoutError(f"no connection within {timeout_s:g} s")
    raise first


#: pseudo message type the session yields when the start fallback is due
_FALLBACK = -1


#: A sweep counter this far behind the last one is a message that arrived late; farther, the
#: counter went on past a loss (16 bits wrap in under a second at 80 000 messages a second).
LATE_SWEEPS = 1024


class _Session:
    """One TCP connection to the radar: framing, timeouts, and the sweep counter."""

    def __init__(self, params: NavtechSource.Params, address: str, halt: threading.Event | None = None) -> None:
        self.params = params
        self.address = address
        self.halt = halt
        self.parser = codec.MessageParser(params.max_payload_bytes)
        self.sock: socket.socket | None = None
        self.messages_lost = 0
        self.rows_received = 0
        self.bad_headers = 0             # oversized lengths and type 0, skipped by resynchronising
        self._last_sweep: int | None = None
        self._pending: list[codec.Message] = []

    def connect(self) -> None:
        """Connect within ``connect_timeout_s``, in attempts of at most half a second, so that
        a halt (the consumer stopping) is taken between them; raises _Halted then."""
        p = self.params
        deadline = time.monotonic() + p.connect_timeout_s
        addresses = self._resolve(deadline)
        while True:
            if self.halt is not None and self.halt.is_set():
                raise _Halted
            remaining = deadline - time.monotonic()
            try:
                self.sock = _connect_any(addresses, max(min(remaining, _CONNECT_SLICE_S), 1e-3))
                break
            except TimeoutError:
                if remaining <= _CONNECT_SLICE_S:
                    raise DataError(f"navtech {self.address}: cannot connect (timed out after "
                                    f"{p.connect_timeout_s:g} s)") from None
            except OSError as exc:
                raise DataError(f"navtech {self.address}: cannot connect ({exc.strerror or exc})") from None
        self.sock.settimeout(min(p.read_timeout_s, 0.5))

    def _resolve(self, deadline: float) -> list[tuple]:
        """The host's addresses, looked up in a thread of its own: the system's resolver has no
        timeout, so it is waited for until ``deadline`` in slices, a halt taken between them."""
        p, found = self.params, {}

        def look_up() -> None:
            try:
                found["addresses"] = socket.getaddrinfo(p.host, p.port, type=socket.SOCK_STREAM)
            except Exception as exc:  # noqa: BLE001 - OSError, or UnicodeError for a name IDNA refuses
                found["error"] = exc

        lookup = threading.Thread(target=look_up, name=f"navtech {self.address} lookup", daemon=True)
        lookup.start()
        while lookup.is_alive():
            if self.halt is not None and self.halt.is_set():
                raise _Halted
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DataError(f"navtech {self.address}: cannot connect (the host name was not resolved "
                                f"within {p.connect_timeout_s:g} s)")
            lookup.join(min(remaining, _CONNECT_SLICE_S))
        if "error" in found:
            exc = found["error"]
            raise DataError(f"navtech {self.address}: cannot connect ({getattr(exc, 'strerror', None) or exc})")
        if not found.get("addresses"):
            raise DataError(f"navtech {self.address}: cannot connect (the host name has no address)")
        return found["addresses"]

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
                drained = self._drain()
                for i, message in enumerate(drained):
                    if message.message_type == MessageType.CONFIGURATION:
                        self._pending = drained[i + 1:]          # what came after it: messages() has them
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

    def messages(self, *, fallback_at: float | None,
                 refusal: Callable[[], str | None] = lambda: None) -> Iterator[codec.Message]:
        """Every message from now on; raises ConnectionLost or RadarStalled.

        The stall's clock is reset only by rows the consumer took (``rows_received`` grew): a
        radar that sends rows which do not fit its configuration stalls too, and the error
        says why they were refused (``refusal()``, the last reason). None is declared before
        the fallback start (at ``fallback_at``) was tried, however short the read timeout.
        """
        p = self.params
        data_deadline = time.monotonic() + p.read_timeout_s
        while True:
            for message in self._drain():
                rows = self.rows_received
                yield message
                if self.rows_received > rows:
                    # from after the yield: a wait for room in the queue is no stall of the radar
                    data_deadline = time.monotonic() + p.read_timeout_s
                    fallback_at = None
            now = time.monotonic()
            if fallback_at is not None and now >= fallback_at:
                fallback_at = None
                data_deadline = now + p.read_timeout_s
                yield codec.Message(_FALLBACK, 0, b"")
            if now >= data_deadline and fallback_at is None:     # a stall once the fallback start was tried
                reason = refusal()
                raise RadarStalled(f"no FFT data for {p.read_timeout_s:g} s (the radar stalled or stopped streaming)"
                                   if reason is None else
                                   f"no usable FFT data for {p.read_timeout_s:g} s: messages refused ({reason})")
            self._receive()

    def count_sweep(self, counter: int) -> None:
        """Count the messages missing before this sweep counter (16 bits, wrapping): a repeat of
        the last misses none, and one at most :data:`LATE_SWEEPS` behind it arrived late (two
        messages swapped), so it is no longer missing."""
        if self._last_sweep is not None:
            behind = (self._last_sweep - counter) % 65536
            if behind == 0:
                return
            if behind <= LATE_SWEEPS:
                self.messages_lost = max(self.messages_lost - 1, 0)
                return
            self.messages_lost += (counter - self._last_sweep - 1) % 65536
        self._last_sweep = counter

    def _drain(self) -> list[codec.Message]:
        pending, self._pending = self._pending, []
        return pending + list(self.parser.messages(on_error=self._on_bad_header))

    def _on_bad_header(self, exc: ProtocolError) -> None:
        self.bad_headers += 1

    def _receive(self) -> None:
        if self.halt is not None and self.halt.is_set():
            raise _Halted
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
