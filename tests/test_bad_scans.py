"""``on_bad_scan``: each kind of bad scan stops the run with its error, or is skipped and counted."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

import radarmap
from radarmap import BuildContext, DataError, GridSpec, Pose2D, Scan, ScanSource, SourceParams
from radarmap.cli import main
from radarmap.formats import oxford


@pytest.fixture
def log(tmp_path):
    """Six scans of the simulated car park in the Oxford format, and a config that maps them."""
    folder = tmp_path / "log"
    assert main(["simulate", "--out", str(folder), "--set", "n_scans=6", "--set", "n_azimuths=60",
                 "--set", "n_bins=200"]) == 0
    return folder, sorted((folder / "radar").glob("*.png"))


def corrupt(path):
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00garbage" * 10)


def truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def narrow(path):
    stamps = int(path.stem) + np.arange(60)
    oxford.encode_polar_png(path, stamps, np.arange(60) * 93, np.zeros((60, 150), np.uint8))


def invalid(path):
    image = oxford.decode_polar_png(path)
    oxford.encode_polar_png(path, image.timestamps_us, image.encoder, image.counts, valid=np.zeros(60, bool))


def late(path):
    """Azimuths stamped an hour after the file name (and outside the odometry)."""
    image = oxford.decode_polar_png(path)
    oxford.encode_polar_png(path, image.timestamps_us + 3_600_000_000, image.encoder, image.counts)


BAD = {
    "corrupt": (corrupt, r"cannot decode PNG \(.*\); the file is corrupt or truncated"),
    "truncated": (truncate, r"cannot decode PNG \(.*\); the file is corrupt or truncated"),
    "narrow": (narrow, r"has 150 range bins, expected 200 like the scans before it"),
    "no valid azimuth": (invalid, r"no azimuth has the valid flag \(byte 10 = 255\)"),
    "stamped an hour late": (late, r"its first azimuth is stamped \d+, \+3600\.000 s from the file name"),
}


@pytest.mark.parametrize("kind", BAD)
def test_a_bad_scan_fails_the_run_naming_its_file(log, tmp_path, capsys, kind):
    folder, pngs = log
    damage, message = BAD[kind]
    damage(pngs[2])
    code = main(["run", str(folder / "log.yaml"), "--quiet", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1 and err.startswith(f"radarmap: data error: {pngs[2]}: ") and err.count("\n") == 1
    assert re.search(message, err)
    assert not (tmp_path / "out").exists()                  # nothing written half


@pytest.mark.parametrize("kind", BAD)
def test_skip_keeps_the_run_going_and_counts_the_scan(log, tmp_path, capsys, kind):
    folder, pngs = log
    damage, message = BAD[kind]
    damage(pngs[2])
    code = main(["run", str(folder / "log.yaml"), "--out", str(tmp_path / "out"), "--set", "source.on_bad_scan=skip"])
    out = capsys.readouterr().out
    assert code == 0
    record = json.loads((tmp_path / "out" / "run.json").read_text())
    assert record["scans"]["processed"] == 5 and record["scans"]["skipped"] == 1
    assert record["scans"]["skipped_errors"][0].startswith(f"{pngs[2]}: ")
    assert re.search(message, record["scans"]["skipped_errors"][0])
    assert "skipped   1 bad scans (on_bad_scan: skip)" in out


def test_skipping_reaches_max_scans_with_the_scans_after(log):
    folder, pngs = log
    corrupt(pngs[0])
    source = radarmap.create("source", {"type": "oxford", "path": str(folder), "poses": "identity",
                                        "on_bad_scan": "skip", "max_scans": 5})
    scans = list(source)
    assert [s.index for s in scans] == [1, 2, 3, 4, 5] and len(source.skipped_scans) == 1


class Values(ScanSource):
    """A source whose second scan holds a NaN, an infinity or a negative power."""

    name = "values"

    def __init__(self, params, *, context, value):
        super().__init__(params, context=context)
        self.value = value

    def _scans(self):
        for index in range(3):
            def read(index=index):
                power = np.ones((4, 8))
                if index == 1:
                    power[2, 5] = self.value
                return Scan(power=power, azimuths_rad=np.linspace(0, 6, 4), resolution_m=1.0, timestamp_us=index,
                            pose=Pose2D(), index=index, label=f"values scan {index}")
            yield read


@pytest.mark.parametrize("value, message", [
    (np.nan, "values scan 1: power is nan at azimuth 2, bin 5 (1 such bins); expected finite linear power"),
    (np.inf, "values scan 1: power is inf at azimuth 2, bin 5 (1 such bins); expected finite linear power"),
    (-1.0, "values scan 1: power is negative (-1) at azimuth 2, bin 5; expected linear power >= 0 "
           "(convert dB at the source)"),
])
def test_bad_values_fail_or_are_skipped(value, message):
    context = BuildContext(GridSpec(), np.random.default_rng(0))
    with pytest.raises(DataError) as error:
        list(Values(SourceParams(), context=context, value=value))
    assert str(error.value) == message
    skipping = Values(SourceParams(on_bad_scan="skip"), context=context, value=value)
    assert [s.index for s in skipping] == [0, 2] and skipping.skipped_scans == [message]


def test_on_bad_scan_must_be_fail_or_skip(log, capsys):
    folder, _ = log
    assert main(["check", str(folder / "log.yaml"), "--set", "source.on_bad_scan=ignore"]) == 1
    assert "source.on_bad_scan:" in capsys.readouterr().err

