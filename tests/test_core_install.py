"""``pip install .`` alone (no extras), in a fresh virtual environment: the core maps the simulator
and the Oxford scans; what an extra brings says in one line what to install."""

from __future__ import annotations

import json
import subprocess

import pytest

from conftest import OXFORD, REPO
from venvs import RUN_TIMEOUT_S, completed

# one fresh install serves the module: its tests share a worker when the suite runs in parallel
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("fresh_install")]


def radarmap(installed, *args: str) -> subprocess.CompletedProcess:
    tmp, bin_dir, env = installed
    return subprocess.run([str(bin_dir / "radarmap"), *args], capture_output=True, text=True, env=env, cwd=tmp,
                          timeout=RUN_TIMEOUT_S)


def test_the_extras_are_not_installed(fresh_install):
    tmp, bin_dir, env = fresh_install
    probe = completed([str(bin_dir / "python"), "-c", "import importlib.util as u; "
                       "print([m for m in ('rosbags', 'dask', 'distributed', 'kiss_icp') if u.find_spec(m)])"], env=env)
    assert probe.stdout.strip() == "[]"


def test_the_default_pipeline_runs_from_the_core(fresh_install):
    out = fresh_install[0] / "default"
    result = radarmap(fresh_install, "run", "--quiet", "--set", "source.max_scans=3", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "run.json").read_text())["scans"]["processed"] == 3


def test_the_oxford_config_runs_from_the_core(fresh_install):
    if not (OXFORD / "radar").is_dir():
        pytest.skip(f"real data not found at {OXFORD}")
    out = fresh_install[0] / "oxford"
    result = radarmap(fresh_install, "run", str(REPO / "configs" / "oxford.yaml"), "--quiet",
                      "--set", f"source.path={OXFORD}", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "run.json").read_text())["scans"]["processed"] == 11


def test_a_rosbag_config_says_which_extra_it_needs(fresh_install):
    bag = fresh_install[0] / "drive.bag"
    bag.write_bytes(b"")
    result = radarmap(fresh_install, "run", "--set", "source.type=rosbag", "--set", f"source.path={bag}",
                      "--out", str(fresh_install[0] / "bag"))
    assert result.returncode == 1
    assert result.stderr == ("radarmap: source.type: rosbag needs the optional package rosbags: "
                             "pip install 'radarmap[ros]'\n")
    assert not (fresh_install[0] / "bag").exists()


def test_the_kiss_icp_odometry_says_which_extra_it_needs(fresh_install):
    result = radarmap(fresh_install, "run", "--set", "odometry.type=kiss_icp", "--out", str(fresh_install[0] / "kiss"))
    assert result.returncode == 1
    assert result.stderr == ("radarmap: odometry.type: kiss_icp needs the optional package kiss-icp: "
                             "pip install 'radarmap[kiss]'\n")


def test_a_sweep_says_which_extra_it_needs(fresh_install):
    result = radarmap(fresh_install, "sweep", "default", "--grid", "detector.pfa=1e-3,1e-4",
                      "--out", str(fresh_install[0] / "sweep"))
    assert result.returncode == 1
    assert result.stderr == ("radarmap: radarmap sweep needs the optional package dask: "
                             "pip install 'radarmap[dask]'\n")


def test_the_plugin_listing_names_what_an_extra_would_bring(fresh_install):
    result = radarmap(fresh_install, "plugins")
    assert result.returncode == 0, result.stderr
    rosbag = [line for line in result.stdout.splitlines() if line.split()[:2] == ["source", "rosbag"]]
    assert len(rosbag) == 1 and "pip install 'radarmap[ros]'" in rosbag[0]
    assert any(line.split()[:2] == ["source", "navtech"] for line in result.stdout.splitlines())
