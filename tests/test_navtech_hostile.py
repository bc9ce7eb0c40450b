"""The live source against a radar that sends what it should not: rows that do not fit its
configuration, configurations cut short or declaring huge revolutions, a stray 16-bit row, a
second row on the last azimuth; a consumer that stops while the reader reconnects; a host name
the resolver never answers; and the emulator against a client that asks without reading."""

from __future__ import annotations

import logging
import socket
import threading
import time

import numpy as np
import pytest

from radarmap import BuildContext, DataError, GridSpec, create
from radarmap_plugins.navtech import codec
from radarmap_plugins.navtech.assembler import RevolutionAssembler
from radarmap_plugins.navtech.codec import MessageType, RadarConfiguration
from radarmap_plugins.navtech.emulator import MAX_UNREAD_BYTES, Emulator, Row
from helpers import Observer

BINS = 8
AZIMUTHS = 4
T0_NS = 1_700_000_000_000_000_000


def configuration_message(*, bins=BINS, azimuths=AZIMUTHS, width=1, bin_size_m=0.5, encoder=400) -> bytes:
    return codec.encode_message(MessageType.CONFIGURATION, codec.encode_configuration(
        RadarConfiguration(azimuth_samples=azimuths, bin_size_m=bin_size_m, range_in_bins=bins, encoder_size=encoder,
                           rotation_hz=4.0, packet_rate=16, data_width_bytes=width)))


def row_message(k: int, *, bins=BINS, high=False, t_ns=None) -> bytes:
    """Row ``k`` of the stream: azimuth ``k % 4``, a quarter of a revolution apart in time."""
    values = np.full(bins, k % 200, np.uint16 if high else np.uint8)
    row = codec.FftRow(k % 65536, 100 * (k % AZIMUTHS), T0_NS + k * 62_500_000 if t_ns is None else t_ns, values)
    kind = MessageType.HIGH_PRECISION_FFT_DATA if high else MessageType.FFT_DATA
    return codec.encode_message(kind, codec.encode_fft(row, high_precision=high))


class Radar:
    """A scripted radar on loopback: ``script(connection)`` runs for each connection."""

    def __init__(self, script, first: bytes | None = None) -> None:
        self.first = configuration_message() if first is None else first
        self.server = socket.socket()
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(4)
        self.port = self.server.getsockname()[1]
        self.script = script
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                connection, _ = self.server.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(connection,), daemon=True).start()

    def _serve(self, connection: socket.socket) -> None:
        try:
            with connection:
                connection.sendall(self.first)
                connection.recv(22)                              # the start message
                self.script(connection)
                time.sleep(2.0)
        except OSError:
            pass

    def close(self) -> None:
        self.server.close()


@pytest.fixture
def radar():
    made = []

    def make(script, first=None):
        made.append(Radar(script, first))
        return made[-1]

    yield make
    for r in made:
        r.close()


def navtech(port: int, **extra):
    section = {"type": "navtech", "port": port, "read_timeout_s": 0.6, "backoff_s": 0.05,
               "start_fallback_s": 0.2, "reconnect_attempts": 0, "when_behind": "block", **extra}
    return create("source", section, context=BuildContext(GridSpec(), np.random.default_rng(0)))


def test_rows_that_never_fit_the_configuration_are_a_stall_that_says_why(radar):
    """Contoured rows (5 bins where the configuration says 8) reset no clock: the run ends
    within the read timeout, naming the rows' fault, instead of waiting for ever."""
    def script(connection):
        for k in range(400):
            connection.sendall(row_message(k, bins=5))
            time.sleep(0.005)

    source = navtech(radar(script).port)
    start = time.monotonic()
    with pytest.raises(DataError, match="FFT rows have 5 bins, the configuration says 8"):
        list(source)
    assert time.monotonic() - start < 5.0
    assert source.report()["bad_messages"] > 10


def test_a_configuration_cut_short_mid_stream_is_refused_and_the_old_one_kept(radar):
    """A configuration whose declared length swallows the next message's signature would read
    its bin size from that message's bytes: it is refused, the stream goes on."""
    def script(connection):
        cut = configuration_message(bin_size_m=0.25)
        length = int.from_bytes(cut[18:22], "big")
        cut = cut[:18] + length.to_bytes(4, "big") + cut[22:-3]        # 3 bytes short, length unchanged
        connection.sendall(b"".join([row_message(k) for k in range(6)] + [cut]
                                    + [row_message(k) for k in range(6, 20)]))

    source = navtech(radar(script).port, max_scans=3)
    scans = list(source)
    assert [s.resolution_m for s in scans] == [0.5, 0.5, 0.5]
    assert source.report()["bad_messages"] == 1


def test_the_fixed_part_and_the_protobuf_bin_size_must_agree():
    payload = codec.encode_configuration(RadarConfiguration(azimuth_samples=400, bin_size_m=0.0438095,
                                                            range_in_bins=3768, encoder_size=5600,
                                                            rotation_hz=4.0, packet_rate=1600))
    assert codec.decode_configuration(payload).bin_size_m == pytest.approx(0.0438095, rel=1e-6)
    field_10 = payload.rindex(bytes([0x55]))                      # field 10, fixed32: its tag
    garbled = payload[:field_10 + 1] + np.float32(3.79e-37).tobytes() + payload[field_10 + 5:]
    with pytest.raises(codec.ProtocolError, match="expected the fixed part's bin size 0.0438 m"):
        codec.decode_configuration(garbled)


@pytest.mark.parametrize("mid_stream", [False, True])
def test_a_configuration_declaring_a_huge_revolution_is_refused_before_allocating(radar, mid_stream):
    """On connection it is an error at once; mid-stream the configuration in force stays, and
    the rows that follow, which do not fit it, end the run saying why."""
    huge = configuration_message(azimuths=65535, bins=65535, width=2)

    def script(connection):
        if mid_stream:
            connection.sendall(huge)
        for k in range(100):
            connection.sendall(row_message(k, bins=65535, high=True))
            time.sleep(0.01)

    source = navtech(radar(script, first=None if mid_stream else huge).port)
    with pytest.raises(DataError, match=r"azimuth_samples 65535 x range_in_bins 65535 x data_width 2 bytes is "
                                        r"8589672450 bytes a revolution; expected at most max_revolution_bytes"):
        list(source)


def test_a_stray_sixteen_bit_row_is_refused_and_the_run_goes_on(radar):
    def script(connection):
        stream = [row_message(k) for k in range(6)] + [row_message(6, high=True)]
        connection.sendall(b"".join(stream + [row_message(k) for k in range(7, 24)]))

    source = navtech(radar(script).port, max_scans=4)
    assert len(list(source)) == 4
    report = source.report()
    assert report["bad_messages"] == 1
    assert report["messages_lost"] == 0           # the refused row arrived: it is no gap in the sweep


def test_iterating_again_starts_from_whole_revolutions_of_the_new_session(radar):
    """The revolution in progress when the first iteration stops is not finished with rows of
    the second connection."""
    connections = []

    def script(connection):
        # a revolution and a half; the second connection begins half-way round, at azimuth 2
        first = 0 if not connections else 10
        connections.append(connection)
        connection.sendall(b"".join(row_message(k) for k in range(first, first + 6)))

    port = radar(script).port
    source = navtech(port, max_scans=1)
    first = list(source)
    again = list(source)
    for scans in (first, again):
        times = scans[0].azimuth_timestamps_us
        assert len(scans) == 1 and np.all(np.diff(times) == 62_500)          # one revolution's rows


def _close_while_reconnecting(source, after_first=lambda: None) -> None:
    """Read a scan, let the reader lose its connection and reconnect for a second, close the
    source: it returns within 2 s and leaves no reader thread."""
    scans = iter(source)
    next(scans)
    after_first()
    time.sleep(1.0)                                  # the connection lost, the reader reconnecting
    start = time.monotonic()
    source.close()
    assert time.monotonic() - start < 2.0
    assert not any("navtech-reader" in t.name for t in threading.enumerate())


def test_a_consumer_stopping_while_the_reader_reconnects_is_not_kept_waiting(radar):
    """The radar's address stops answering (its accept queue full: connections neither open nor
    fail); closing the source returns long before the connection timeout."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(0)
    port = server.getsockname()[1]
    fillers = []

    def radar_then_silence():
        connection, _ = server.accept()
        connection.sendall(configuration_message())
        connection.recv(22)
        connection.sendall(b"".join(row_message(k) for k in range(5)))
        for _ in range(3):                           # fill the accept queue
            filler = socket.socket()
            filler.setblocking(False)
            try:
                filler.connect(("127.0.0.1", port))
            except BlockingIOError:
                pass
            fillers.append(filler)
        time.sleep(0.2)
        connection.close()

    threading.Thread(target=radar_then_silence, daemon=True).start()
    source = navtech(port, connect_timeout_s=30.0, reconnect_attempts=3)
    try:
        _close_while_reconnecting(source)
    finally:
        server.close()
        for filler in fillers:
            filler.close()


def test_a_second_row_on_the_last_azimuth_is_a_duplicate_not_a_revolution():
    assembler = RevolutionAssembler(4, 400)
    finished = []
    for k, encoder in enumerate([0, 100, 200, 300, 399, 0, 100, 200, 300]):
        revolution = assembler.add(encoder, k, np.zeros(3, np.uint8))
        if revolution is not None:
            finished.append(revolution)
    assert [len(r.encoders) for r in finished] == [4, 4]
    assert assembler.tally.duplicate_rows == 1
    assert assembler.tally.revolutions_dropped == 0 and assembler.tally.partial_revolutions == 0


#: The emulator's radar in the tests of its clients: 400 azimuths of 8 bins, rows without end.
EMULATED = RadarConfiguration(azimuth_samples=400, bin_size_m=0.5, range_in_bins=8, encoder_size=5600,
                              rotation_hz=4.0, packet_rate=1600)


def _endless_rows():
    k = 0
    while True:
        yield Row(14 * (k % 400), 1_700_000_000_000_000 + k * 625, np.zeros(8, np.uint8))
        k += 1


def test_the_emulator_keeps_a_client_that_asks_without_reading_bounded():
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    with Emulator(_endless_rows(), EMULATED, rate=0, keepalive_s=0) as emu:
        client = socket.create_connection(("127.0.0.1", emu.port))
        client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        requests = codec.encode_message(MessageType.CONFIGURATION_REQUEST) * 10_000
        largest = 0
        for i in range(40):                          # 400 000 requests, 17 MB of answers if all were kept
            client.sendall(requests)
            if i % 10 == 9:
                time.sleep(0.2)
                largest = max(largest, emu.clients[0].writer.transport.get_write_buffer_size())
        client.close()
    assert 0 < largest < MAX_UNREAD_BYTES + 1024


def test_a_host_name_the_resolver_never_answers_is_a_timeout_not_a_hang(radar, monkeypatch):
    """The system's resolver has no timeout of its own (a DNS server that never answers holds
    ``getaddrinfo`` for as long as the resolver's retries take). The lookup is waited for within
    ``connect_timeout_s``, in slices (Ctrl-C and a closing consumer are taken between them);
    before, ``socket.create_connection`` waited as long as the resolver did, and so did a
    consumer closing the source while its reader looked the host up again to reconnect."""
    answered = threading.Event()
    resolve = socket.getaddrinfo

    def never_answers(*args, **kwargs):
        answered.wait(30.0)
        raise socket.gaierror(socket.EAI_AGAIN, "Temporary failure in name resolution")

    def script(connection):
        connection.sendall(b"".join(row_message(k) for k in range(5)))
        connection.close()

    port = radar(script).port
    try:
        monkeypatch.setattr(socket, "getaddrinfo", never_answers)
        start = time.monotonic()
        with pytest.raises(DataError, match=r"radar\.example:3000: cannot connect \(the host name was not "
                                            r"resolved within 1 s\)"):
            next(iter(navtech(3000, host="radar.example", connect_timeout_s=1.0)))
        assert time.monotonic() - start < 2.5
        # the reader reconnecting after the radar closed the connection, the lookup hanging
        monkeypatch.setattr(socket, "getaddrinfo", resolve)
        source = navtech(port, connect_timeout_s=30.0, reconnect_attempts=3)
        _close_while_reconnecting(source, lambda: monkeypatch.setattr(socket, "getaddrinfo", never_answers))
    finally:
        answered.set()


def test_a_host_name_that_does_not_resolve_says_so(monkeypatch):
    def unknown(*args, **kwargs):
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")

    monkeypatch.setattr(socket, "getaddrinfo", unknown)
    with pytest.raises(DataError, match=r"radar\.example:3000: cannot connect \(Name or service not known\)"):
        next(iter(navtech(3000, host="radar.example")))
    monkeypatch.undo()
    # a name IDNA refuses: its UnicodeError said, not "no address" (and no traceback from the thread)
    with pytest.raises(DataError, match=r"a\.\.b:3000: cannot connect \(.*idna.*\)"):
        next(iter(navtech(3000, host="a..b")))


def test_a_host_with_several_addresses_shares_each_attempt_between_them(monkeypatch):
    """Each address gets an equal share of the half-second attempt (a halt is taken between
    attempts); an address that timed out makes the attempt a timeout, tried again until
    ``connect_timeout_s``, where one refusing at once ended the run before; otherwise the first
    address's error is the one reported, as ``socket.create_connection`` reports it."""
    from radarmap_plugins.navtech.source import _connect_any

    attempts = []

    class Fake:
        def __init__(self, family, kind, protocol):
            self.timeout = None

        def settimeout(self, timeout):
            self.timeout = timeout

        def connect(self, address):
            attempts.append((address, self.timeout))
            raise {"slow": TimeoutError("timed out"), "refusing": ConnectionRefusedError(111, "Connection refused"),
                   "unreachable": OSError(101, "Network is unreachable")}[address[0]]

        def close(self):
            pass

    monkeypatch.setattr(socket, "socket", Fake)
    entry = (socket.AF_INET, socket.SOCK_STREAM, 6, "")
    with pytest.raises(TimeoutError):
        _connect_any([(*entry, ("slow", 1)), (*entry, ("refusing", 1))], 0.5)
    assert attempts == [(("slow", 1), 0.25), (("refusing", 1), 0.25)]
    with pytest.raises(ConnectionRefusedError):
        _connect_any([(*entry, ("refusing", 1)), (*entry, ("unreachable", 1))], 0.5)


def test_a_repeated_sweep_counter_loses_no_message(radar):
    """One message sent twice counted 65535 messages lost (the counter's step wrapped)."""
    def script(connection):
        for k in range(12):
            connection.sendall(row_message(k))
            if k == 5:
                connection.sendall(row_message(k))

    source = navtech(radar(script).port, max_scans=2)
    assert len(list(source)) == 2
    report = source.report()
    assert (report["messages_lost"], report["duplicate_rows"]) == (0, 1)


def test_a_sweep_counter_that_skips_counts_what_it_skipped():
    from radarmap_plugins.navtech.source import _Session

    session = _Session(navtech(1).params, "radar")
    for counter in (65534, 65535, 2, 2, 1, 5):     # wraps past 0 (missing); 1 late; a repeat; 3 and 4 missing
        session.count_sweep(counter)
    assert session.messages_lost == 3
    for counter in (10, 12, 11, 13):               # a swap: nothing lost
        session.count_sweep(counter)
    assert session.messages_lost == 3 + 4        # 6 to 9, between 5 and 10
    session.count_sweep(13 + 40000)                # a long loss is counted, not taken for a late message
    assert session.messages_lost == 7 + 39999


def test_a_configuration_refused_closes_the_connection(radar):
    """describe() raised, but the socket stayed open as long as the error was kept."""
    closed = threading.Event()
    source = navtech(radar(lambda connection: closed.set(), first=configuration_message(bins=0)).port)
    with pytest.raises(DataError, match="4 azimuths x 0 bins; expected both above 0") as refused:
        source.describe()
    assert closed.wait(2.0) and refused.value is not None


def test_a_configuration_sent_right_after_the_first_is_in_force(radar):
    """The messages that came in the same read as the first configuration were dropped: the
    radar's updated geometry was lost and its rows refused."""
    def script(connection):
        for k in range(40):
            row = codec.FftRow(k, 100 * (k % 8), T0_NS + k * 31_250_000, np.full(16, 7, np.uint8))
            connection.sendall(codec.encode_message(MessageType.FFT_DATA, codec.encode_fft(row, high_precision=False)))

    first = configuration_message() + configuration_message(azimuths=8, bins=16, encoder=800)
    scans = list(navtech(radar(script, first=first).port, max_scans=2))
    assert [scan.power.shape for scan in scans] == [(8, 16), (8, 16)]


def test_a_start_fallback_due_after_the_read_timeout_is_still_tried():
    """A read timeout shorter than start_fallback_s (each valid alone) declared the stall before
    the fallback start was sent: a radar without the non-contour start was never mapped."""
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)

    def rows():
        k = 0
        while True:
            yield Row(100 * (k % AZIMUTHS), 1_700_000_000_000_000 + k * 62_500, np.zeros(BINS, np.uint8))
            k += 1

    configuration = RadarConfiguration(azimuth_samples=AZIMUTHS, bin_size_m=0.5, range_in_bins=BINS, encoder_size=400,
                                       rotation_hz=4.0, packet_rate=16)
    with Emulator(rows(), configuration, rate=0, keepalive_s=0, non_contour=False) as emu:
        source = navtech(emu.port, max_scans=2, read_timeout_s=0.5, start_fallback_s=1.0)
        assert len(list(source)) == 2
    assert source.report()["stalls"] == 0


def test_an_observer_failing_at_the_start_leaves_no_connection_open(radar):
    """The source had connected to describe itself; the run raised and never closed it."""
    import radarmap

    closed = threading.Event()

    def script(connection):
        while connection.recv(4096):
            pass
        closed.set()

    class Failing(Observer):
        def run_started(self, info):
            raise RuntimeError("viewer could not start")

    port = radar(script).port
    with pytest.raises(radarmap.PluginError, match="viewer could not start") as failed:
        radarmap.run({"source": {"type": "navtech", "port": port, "read_timeout_s": 0.6, "start_fallback_s": 0.2},
                      "noise_model": "exponential", "detector": "fixed", "likelihood": "fixed_pd",
                      "filter": "binary_bayes", "output": {"exporters": []}}, observers=[Failing()])
    assert closed.wait(2.0) and failed.value is not None


def test_the_emulator_streams_past_a_client_that_does_not_read():
    """A client that never started streaming and read none of its answers held up the stream of
    the one that did (every client's buffer was waited for)."""
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    with Emulator(_endless_rows(), EMULATED, rate=0, keepalive_s=0) as emu:
        idle = socket.create_connection(("127.0.0.1", emu.port))
        idle.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        idle.sendall(codec.encode_message(MessageType.CONFIGURATION_REQUEST) * 100_000)
        deadline = time.monotonic() + 5.0
        unread = lambda: emu.clients[0].writer.transport.get_write_buffer_size() if emu.clients else 0  # noqa: E731
        while unread() < 2**19 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert unread() >= 2**19
        source = navtech(emu.port, max_scans=3, read_timeout_s=1.0)
        assert len(list(source)) == 3
        idle.close()
