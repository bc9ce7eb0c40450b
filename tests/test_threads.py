"""The ``threads`` setting: the compiled kernels' thread count, which never changes a result."""

from __future__ import annotations

import numba
import numpy as np
import pytest

import radarmap
from helpers import Observer

SHORT = ["source.max_scans=6", "detector.type=os", "detector.pfa=1e-6", "likelihood.type=swerling1",
         "likelihood.non_detection=snr_prior", "filter.type=moment", "output.exporters=[]"]


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="one core")
@pytest.mark.parametrize("filter_section", ["{type: moment}", "{type: particle, n_particles: 20}",
                                            "{type: particle, n_particles: 10, mixing: full, n_likelihood_samples: 3}"])
def test_a_run_maps_the_same_with_one_thread_and_with_two(tmp_path, filter_section):
    maps = [radarmap.run("default", overrides=[*SHORT, f"filter={filter_section}", f"threads={n}"],
                         out=tmp_path / str(n)).occupancy_map
            for n in (1, 2)]
    for field in ("mean", "variance", "observations"):
        np.testing.assert_array_equal(getattr(maps[0], field), getattr(maps[1], field))


def test_threads_is_checked_and_recorded(tmp_path):
    with pytest.raises(radarmap.ConfigError, match="threads: must be a positive integer"):
        radarmap.check("default", overrides=["threads=0"])
    with pytest.raises(radarmap.ConfigError, match="threads"):
        radarmap.check("default", overrides=["threads=two"])
    report = radarmap.run("default", overrides=[*SHORT, "source.max_scans=1", "threads=1"], out=tmp_path)
    assert report.record["config"]["threads"] == 1 and report.record["environment"]["threads"] == 1
    # more than numba has: capped, and run.json says what the run used (it said 99 alone)
    many = radarmap.run("default", overrides=[*SHORT, "source.max_scans=1", "threads=99"], out=tmp_path / "many")
    assert many.record["environment"]["threads"] == numba.config.NUMBA_NUM_THREADS
    assert "threads" not in radarmap.check("default")              # null: every core, not written
    assert radarmap.check("default", overrides=["threads=2"])["threads"] == 2


def test_a_run_gives_the_caller_its_thread_count_back(tmp_path):
    """A library caller's own numba code ran on the run's thread count after it (numba's
    setting is the calling thread's)."""
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        radarmap.run("default", overrides=[*SHORT, "source.max_scans=1", f"threads={numba.config.NUMBA_NUM_THREADS}"],
                     out=tmp_path / "a")
        assert numba.get_num_threads() == 1
        class Failing(Observer):
            def scan_done(self, step):
                raise RuntimeError("a viewer failed")

        with pytest.raises(radarmap.PluginError, match="a viewer failed"):
            radarmap.run("default", overrides=[*SHORT, "source.max_scans=1", "threads=2"], out=tmp_path / "b",
                         observers=[Failing()])
        assert numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(before)
