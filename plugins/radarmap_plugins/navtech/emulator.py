"""A Navtech radar on loopback: a Colossus server that replays an Oxford-format log.

The emulator behaves as navtech-protocol.md 8.2 describes a radar: a configuration message on
connection and in answer to a configuration request, the FFT stream on start (140, or 21)
until stop (22), keep-alives, at most three clients. It replays every valid row of the log's
scans in order, at the log's own timing scaled by ``rate`` (0: as fast as the client reads),
with the log's timestamps. The replay position belongs to the emulator, not to a connection
(a radar goes on turning): a client that reconnects continues where the stream was, and the
position only advances while some client is streaming.

Faults, each injected once at a given FFT message (counted from 0 over the whole replay),
exercise a client: ``drop`` closes the connection before the message, ``garbage`` sends bytes
that hold no signature before it, ``stall`` stops sending anything (the connection stays
open), ``truncate`` sends only the first half of the message, ``oversize`` sends a header that
declares a payload of 2**31 bytes before it.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from radarmap import DataError
from radarmap.formats import oxford

from . import codec
from .codec import MessageType, RadarConfiguration

FAULTS = ("drop", "garbage", "stall", "truncate", "oversize")
MAX_CLIENTS = 3


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` (one of :data:`FAULTS`) injected at FFT message ``at``."""

    kind: str
    at: int

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``KIND@N``, e.g. ``drop@1000``."""
        kind, _, at = text.partition("@")
        if kind not in FAULTS or not at.isdigit():
            raise ValueError(f"{text!r}: expected KIND@N with KIND one of {', '.join(FAULTS)} and N a message "
                             "number, e.g. drop@1000")
        return cls(kind, int(at))


@dataclass(frozen=True)
class Row:
    """One FFT row of the replay."""

    encoder: int
    timestamp_us: int
    counts: np.ndarray


@dataclass
class OxfordLog:
    """The scans of an Oxford-format log (``radar/<timestamp>.png``), read one at a time."""

    path: Path
    resolution_m: float = oxford.RANGE_RESOLUTION_M
    files: list[Path] = field(init=False)

    def __post_init__(self) -> None:
        radar = self.path / "radar"
        if not radar.is_dir():
            raise DataError(f"{self.path}: not an Oxford-format log (expected a radar/ folder of polar PNGs; "
                            "radarmap simulate writes one)")
        self.files = oxford.scan_files(radar)
        if not self.files:
            raise DataError(f"{radar}: holds no .png scans")
        first = oxford.decode_polar_png(self.files[0])
        self.azimuth_samples, self.range_in_bins = first.counts.shape
        stamps = [int(f.stem) for f in self.files]
        self.period_us = int(np.median(np.diff(stamps))) if len(stamps) > 1 else 250_000

    def configuration(self, *, high_precision: bool = False) -> RadarConfiguration:
        rotation_hz = 1e6 / self.period_us
        return RadarConfiguration(azimuth_samples=self.azimuth_samples, bin_size_m=self.resolution_m,
                                  range_in_bins=self.range_in_bins, encoder_size=oxford.ENCODER_SIZE,
                                  rotation_hz=round(rotation_hz, 3),
                                  # a 16-bit field, for information only
                                  packet_rate=min(int(round(self.azimuth_samples * rotation_hz)), 65535),
                                  data_width_bytes=2 if high_precision else 1)

    def rows(self, repeat: int) -> Iterator[Row]:
        """Every valid row, ``repeat`` times (0: forever), later passes shifted in time."""
        duration_us = int(self.files[-1].stem) - int(self.files[0].stem) + self.period_us
        passes = 0
        while repeat == 0 or passes < repeat:
            for path in self.files:
                image = oxford.decode_polar_png(path)
                if image.counts.shape != (self.azimuth_samples, self.range_in_bins):
                    raise DataError(f"{path}: {image.counts.shape[0]} x {image.counts.shape[1]} bins, expected "
                                    f"{self.azimuth_samples} x {self.range_in_bins} like {self.files[0].name}")
                for i in np.flatnonzero(image.valid):
                    yield Row(int(image.encoder[i]), int(image.timestamps_us[i]) + passes * duration_us,
                              image.counts[i])
            passes += 1


#: A client that leaves this much unread gets no more answers and keep-alives (no drain waits
#: for it there: it must still be heard saying stop), so its buffer stays bounded
MAX_UNREAD_BYTES = 1 << 22


def _has_room(writer: asyncio.StreamWriter) -> bool:
    return writer.transport.get_write_buffer_size() < MAX_UNREAD_BYTES


class _Client:
    def __init__(self, writer: asyncio.StreamWriter) -> None:
        self.writer = writer
        self.streaming = False


class Emulator:
    """A Colossus server on ``host:port`` (port 0: any free port, see :attr:`port`).

    Parameters
    ----------
    rows : iterable of Row
        The FFT rows to stream, in order.
    configuration : RadarConfiguration
    rate : float
        Speed relative to the rows' timestamps; 0 sends as fast as the clients read.
    keepalive_s : float
        Period of keep-alive messages (0: none).
    faults : sequence of Fault
    non_contour : bool
        Answer start message 140; False ignores it, like an old radar (clients fall back to 21).
    """

    def __init__(self, rows, configuration: RadarConfiguration, *, host: str = "127.0.0.1", port: int = 0,
                 rate: float = 1.0, keepalive_s: float = 1.0, faults: Sequence[Fault] = (),
                 non_contour: bool = True, bins_big_endian: bool = True) -> None:
        self._rows = iter(rows)
        self.configuration = configuration
        self.host, self.port = host, port
        self.rate, self.keepalive_s = rate, keepalive_s
        self.faults = {f.at: f.kind for f in faults}
        if len(self.faults) < len(faults):
            raise ValueError("two faults at one message: give one fault per message")
        self.non_contour = non_contour
        self.bins_big_endian = bins_big_endian
        self.clients: list[_Client] = []
        self.messages_sent = 0
        self.connections = 0
        self.finished = False
        self.stalled = False
        self.stops_received = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopped: asyncio.Event | None = None
        self._streaming: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._handlers: set[asyncio.Task] = set()
        self._error: BaseException | None = None

    # --- running ----------------------------------------------------------------------------

    def serve(self, on_ready=None) -> None:
        """Serve until the rows run out (then close every connection) or :meth:`stop`."""
        asyncio.run(self._main(on_ready))

    def start(self) -> Emulator:
        """Serve in a background thread; returns once the port is open."""
        def run() -> None:
            try:
                self.serve()
            except BaseException as exc:             # reported by stop()
                self._error = exc
                self._ready.set()
        self._thread = threading.Thread(target=run, name="navtech-emulator", daemon=True)
        self._thread.start()
        self._ready.wait(10)
        if self._error is not None:
            raise self._error
        return self

    def stop(self) -> None:
        if self._loop is not None and not self._loop.is_closed():
            try:
                self._loop.call_soon_threadsafe(self._stopped.set)
            except RuntimeError:                      # closed meanwhile: the replay has ended
                pass
        if self._thread is not None:
            self._thread.join(10)
        if self._error is not None:
            raise self._error

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    async def _main(self, on_ready) -> None:
        self._loop = asyncio.get_running_loop()
        self._stopped, self._streaming = asyncio.Event(), asyncio.Event()
        server = await asyncio.start_server(self._serve_client, self.host, self.port)
        self.port = server.sockets[0].getsockname()[1]
        self._ready.set()
        if on_ready is not None:
            on_ready(self)
        producer = asyncio.create_task(self._produce())
        keepalive = asyncio.create_task(self._keepalive())
        done = asyncio.create_task(self._stopped.wait())
        try:
            await asyncio.wait({producer, done}, return_when=asyncio.FIRST_COMPLETED)
            if producer.done():
                producer.result()                     # raise what the replay raised
        finally:
            for task in (producer, keepalive, done):
                task.cancel()
            server.close()
            for client in list(self.clients):
                client.writer.close()
            # let every connection's handler see its end, so that none is cancelled mid-read
            if self._handlers:
                await asyncio.wait(self._handlers, timeout=5)
            await server.wait_closed()

    # --- one connection ---------------------------------------------------------------------

    async def _serve_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if len(self.clients) >= MAX_CLIENTS:
            writer.close()
            return
        client = _Client(writer)
        self.clients.append(client)
        self._handlers.add(asyncio.current_task())
        self.connections += 1
        parser = codec.MessageParser()
        try:
            writer.write(self._configuration_message())
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                parser.feed(data)
                # no drain here: a client that has stopped reading must still be heard saying stop
                for message in parser.messages(on_error=lambda exc: None):
                    if writer.transport.is_closing():
                        return
                    self._answer(client, message.message_type)
        except (ConnectionError, OSError):
            pass
        finally:
            self._forget(client)
            writer.close()
            self._handlers.discard(asyncio.current_task())

    def _answer(self, client: _Client, message_type: int) -> None:
        if message_type == MessageType.CONFIGURATION_REQUEST:
            if _has_room(client.writer):
                client.writer.write(self._configuration_message())
        elif message_type == MessageType.START_FFT_DATA or (
                message_type == MessageType.START_NON_CONTOUR_FFT_DATA and self.non_contour):
            client.streaming = True
        elif message_type == MessageType.STOP_FFT_DATA:
            client.streaming = False
            self.stops_received += 1
        self._update_streaming()

    def _update_streaming(self) -> None:
        if any(c.streaming for c in self.clients):
            self._streaming.set()
        else:
            self._streaming.clear()

    def _configuration_message(self) -> bytes:
        return codec.encode_message(MessageType.CONFIGURATION, codec.encode_configuration(self.configuration))

    # --- the stream -------------------------------------------------------------------------

    async def _produce(self) -> None:
        high = self.configuration.data_width_bytes == 2
        kind = MessageType.HIGH_PRECISION_FFT_DATA if high else MessageType.FFT_DATA
        loop = asyncio.get_running_loop()
        clock = None                                   # (loop time, row time) of the pacing origin
        garbage = np.random.default_rng(0)
        for index, row in enumerate(self._rows):
            await self._streaming.wait()
            if self.rate > 0:
                if clock is None:
                    clock = (loop.time(), row.timestamp_us)
                delay = clock[0] + (row.timestamp_us - clock[1]) / 1e6 / self.rate - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
                elif delay < -0.5:                     # paused (no client): restart the pacing here
                    clock = (loop.time(), row.timestamp_us)
            bins = row.counts.astype(np.uint16) if high else row.counts
            fft = codec.FftRow(index % 65536, row.encoder, row.timestamp_us * 1000, bins)
            data = codec.encode_message(kind, codec.encode_fft(fft, high_precision=high,
                                                               bins_big_endian=self.bins_big_endian))
            fault = self.faults.pop(index, None)
            if fault == "stall":
                self.stalled = True
                await self._stopped.wait()
                return
            if fault == "drop":
                for client in list(self.clients):
                    client.writer.transport.abort()
                    self._forget(client)
                await self._streaming.wait()
            elif fault == "garbage":
                noise = garbage.integers(1, 256, 200, dtype=np.uint8).tobytes()   # no 0x00: no signature
                data = noise + data
            elif fault == "truncate":
                data = data[: len(data) // 2]
            elif fault == "oversize":
                data = codec.SIGNATURE + bytes([1, kind]) + (2**31).to_bytes(4, "big") + data
            await self._send(data)
            self.messages_sent += 1
        self.finished = True

    async def _send(self, data: bytes) -> None:
        for client in list(self.clients):
            if client.writer.transport.is_closing():
                self._forget(client)
            elif client.streaming:
                client.writer.write(data)
        for client in list(self.clients):
            if not client.streaming:
                continue                               # one that reads nothing must not hold the stream up
            try:
                await client.writer.drain()
            except (ConnectionError, OSError):
                self._forget(client)
        await asyncio.sleep(0)                         # let the connections' handlers read

    def _forget(self, client: _Client) -> None:
        client.streaming = False
        if client in self.clients:
            self.clients.remove(client)
        self._update_streaming()

    async def _keepalive(self) -> None:
        if self.keepalive_s <= 0:
            return
        message = codec.encode_message(MessageType.KEEP_ALIVE)
        while True:
            await asyncio.sleep(self.keepalive_s)
            if not self.stalled:
                for client in list(self.clients):
                    if not client.writer.transport.is_closing() and _has_room(client.writer):
                        client.writer.write(message)
