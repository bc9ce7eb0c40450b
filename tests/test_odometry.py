"""The odometry kind: ``none`` passes the source's poses through, ``cfear`` estimates them from
the scans (method.md 10), on synthetic scenes with exact truth, on degenerate input, on the
simulated car park and on the real Oxford scans."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

import radarmap
from radarmap import BuildContext, GridSpec, Pose2D, Scan
from radarmap.pipeline import build_pipeline
from radarmap.se2 import compose, inverse, se2_exp
from radarmap.trajectory import Trajectory, read_tum, reference_pose
from radarmap.trajectory_metrics import evaluate_trajectory, relative_errors

OXFORD = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "oxford-radar-robotcar-tiny"
N_AZIMUTHS, N_BINS, RESOLUTION_M, PERIOD_US = 400, 400, 0.25, 250_000


def _room() -> np.ndarray:
    """Walls of a 60 x 40 m yard with a few pillars, sampled every 5 cm: world points, (n, 2)."""
    edges = [((-20, -15), (40, -15)), ((40, -15), (40, 25)), ((40, 25), (-20, 25)), ((-20, 25), (-20, -15)),
             ((5, 5), (12, 5)), ((20, -5), (20, 3))]
    parts = []
    for (x0, y0), (x1, y1) in edges:
        n = int(math.hypot(x1 - x0, y1 - y0) / 0.05)
        t = np.linspace(0.0, 1.0, n)
        parts.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)]))
    return np.concatenate(parts)


def _revolution_poses(start_pose: np.ndarray, twist_per_s: np.ndarray, second_half_per_s: np.ndarray | None,
                      dt_s: np.ndarray) -> np.ndarray:
    """The sensor's poses ``dt_s`` seconds into a revolution: a constant body-frame twist, or
    one twist for the first half of the revolution and another for the second."""
    poses = compose(start_pose, se2_exp(dt_s[:, None] * twist_per_s))
    if second_half_per_s is None:
        return poses
    half_s = 0.5 * PERIOD_US * 1e-6
    middle = compose(start_pose, se2_exp(half_s * twist_per_s))
    later = compose(middle, se2_exp((dt_s - half_s)[:, None] * second_half_per_s))
    return np.where((dt_s < half_s)[:, None], poses, later)


def _scan(world: np.ndarray, twist_per_s: np.ndarray, start_pose: np.ndarray, start_us: int, index: int,
          doppler_s: float = 0.0, second_half_per_s: np.ndarray | None = None) -> tuple[Scan, np.ndarray]:
    """One revolution seen while moving with a constant body-frame twist (or, given
    ``second_half_per_s``, another from mid-revolution on); returns the scan (its poses the
    identity, as a source without odometry gives) and the true azimuth poses. With
    ``doppler_s``, a rising chirp's Doppler shift: each point is measured ``doppler_s`` times its
    closing speed nearer (the speed from the true ranges 1 ms before and after)."""
    azimuths = np.linspace(0.0, 2 * np.pi, N_AZIMUTHS, endpoint=False)
    times = start_us + np.arange(N_AZIMUTHS) * (PERIOD_US // N_AZIMUTHS)
    poses = _revolution_poses(start_pose, twist_per_s, second_half_per_s, (times - start_us) * 1e-6)
    power = np.ones((N_AZIMUTHS, N_BINS))
    step = 2 * np.pi / N_AZIMUTHS
    # every world point in the sensor frame of every azimuth, (n_azimuths, n_points)
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    dx, dy = world[None, :, 0] - poses[:, 0, None], world[None, :, 1] - poses[:, 1, None]
    x, y = c * dx + s * dy, -s * dx + c * dy
    bearing = np.arctan2(y, x) % (2 * np.pi)
    near = np.abs((bearing - azimuths[:, None] + np.pi) % (2 * np.pi) - np.pi) < step / 2
    rows, points = np.nonzero(near)
    ranges = np.hypot(x[rows, points], y[rows, points])
    if doppler_s:
        h_s = 1e-3
        around = [_revolution_poses(start_pose, twist_per_s, second_half_per_s, (times - start_us) * 1e-6 + d)
                  for d in (-h_s, h_s)]
        before, after = (np.hypot(*(world[points] - q[rows, :2]).T) for q in around)
        ranges = ranges - doppler_s * (before - after) / (2 * h_s)
    bins = (ranges / RESOLUTION_M).astype(int)
    inside = bins < N_BINS
    power[rows[inside], bins[inside]] = 1e4                          # 40 dB over a 0 dB floor
    scan = Scan(power=power, azimuths_rad=azimuths, resolution_m=RESOLUTION_M, timestamp_us=int(times[0]),
                pose=Pose2D(), azimuth_timestamps_us=times.astype(np.int64), index=index)
    return scan, poses


def _drive(n: int, twists: list[np.ndarray], doppler_s: float = 0.0,
           second_halves: dict[int, np.ndarray] | None = None) -> tuple[list[Scan], list[np.ndarray]]:
    """``n`` revolutions, scan ``i`` with ``twists[i]`` (and from its mid-revolution on with
    ``second_halves[i]`` where given)."""
    world, second_halves = _room(), second_halves or {}
    pose, scans, truths = np.array([-10.0, 0.0, 0.0]), [], []
    for i in range(n):
        scan, poses = _scan(world, twists[i], pose, 1_600_000_000_000_000 + i * PERIOD_US, i, doppler_s,
                            second_halves.get(i))
        scans.append(scan)
        truths.append(poses)
        pose = _revolution_poses(pose, twists[i], second_halves.get(i), np.array([PERIOD_US * 1e-6]))[0]
    return scans, truths


def _cfear(**params):
    return radarmap.create("odometry", {"type": "cfear", "z_min_db": 20.0, "min_range_m": 1.0, **params},
                           context=BuildContext(GridSpec(), np.random.default_rng(0)))


def _mid(scan: Scan) -> tuple[float, np.ndarray]:
    return reference_pose(scan.azimuth_timestamps_us, scan.poses_per_azimuth(), scan.timestamp_us)


def _relative_to_first(poses: np.ndarray) -> np.ndarray:
    return compose(inverse(poses[0]), poses)


def test_none_is_the_default_and_passes_the_source_poses_through(tmp_path):
    overrides = ["source.max_scans=5", "output.exporters=[npz]"]
    implicit = radarmap.run("default", overrides=overrides, out=tmp_path / "a")
    explicit = radarmap.run("default", overrides=[*overrides, "odometry.type=none"], out=tmp_path / "b")
    assert implicit.record["config"]["odometry"] == {"type": "none"}
    for field in ("mean", "variance", "observations"):
        np.testing.assert_array_equal(getattr(implicit.occupancy_map, field), getattr(explicit.occupancy_map, field))
    # and a pipeline built from objects, without any odometry, maps the same
    assembly = build_pipeline(radarmap.read_config("default", overrides))
    assembly.pipeline.odometry = None
    assembly.pipeline.run()
    np.testing.assert_array_equal(assembly.pipeline.filter.map().mean, implicit.occupancy_map.mean)
    # every run writes its trajectory: here the simulator's true poses at mid-revolution
    trajectory = read_tum(tmp_path / "a" / "trajectory.tum")
    assert len(trajectory) == 5 and "trajectory.tum" in implicit.record["outputs"]
    steps = np.hypot(*np.diff(trajectory.poses[:, :2], axis=0).T)
    np.testing.assert_allclose(steps, 5.0 * 0.25, rtol=1e-6)      # 5 m/s at 4 Hz


def test_cfear_follows_a_car_from_a_cold_start_and_through_a_turn():
    twists = [np.array([8.0, 0.0, 0.0])] * 8 + [np.array([6.0, 0.0, 0.3])] * 8
    scans, truths = _drive(16, twists)
    odometry = _cfear()
    estimated = np.array([_mid(odometry.estimate(scan))[1] for scan in scans])
    truth = _relative_to_first(np.array([_mid(Scan(s.power, s.azimuths_rad, s.resolution_m, s.timestamp_us, Pose2D(),
                                                   s.azimuth_timestamps_us, t))[1] for s, t in zip(scans, truths)]))
    pairs = np.column_stack([np.arange(15), np.arange(1, 16)])
    t_err, r_err = relative_errors(estimated, truth, pairs)
    # a car already moving 2 m a scan is found from the first pair on (not stuck at zero motion)
    assert t_err[0] < 0.1, t_err
    # the scan where the turn begins is the worst: measured 0.086 m and 0.36 deg (0.069 m and
    # 0.31 deg before keyframes were moved again: the turn begins where a revolution begins, so
    # the velocity to the next scan is half wrong for the keyframe before it)
    assert t_err.max() < 0.1 and r_err.max() < 0.5, (t_err, r_err)
    report = odometry.report()
    assert report["cold_starts"] == 1 and report["degenerate"] == 0 and report["scans"] == 16
    # the identity (no odometry) is wrong by the whole motion
    identity_error, _ = relative_errors(np.zeros_like(truth), truth, pairs)
    assert identity_error.min() > 1.4


def test_cfear_falls_back_on_degenerate_scans_without_nan_or_jumps():
    twists = [np.array([4.0, 0.0, 0.0])] * 12
    scans, _ = _drive(12, twists)
    odometry = _cfear()
    poses = [_mid(odometry.estimate(scan))[1] for scan in scans[:6]]
    # no return above z_min (fog): the motion model's prediction, counted
    empty = Scan(np.ones_like(scans[6].power), scans[6].azimuths_rad, RESOLUTION_M, scans[6].timestamp_us, Pose2D(),
                 scans[6].azimuth_timestamps_us, index=6)
    poses.append(_mid(odometry.estimate(empty))[1])
    assert odometry.report()["degenerate"] == 1
    # a scan of NaNs (a broken decoder): the same
    broken = Scan(np.ones_like(scans[7].power), scans[7].azimuths_rad, RESOLUTION_M, scans[7].timestamp_us, Pose2D(),
                  scans[7].azimuth_timestamps_us, index=7)
    object.__setattr__(broken, "power", np.full_like(broken.power, np.nan))
    out = odometry.estimate(broken)
    poses.append(_mid(out)[1])
    assert odometry.report()["degenerate"] == 2 and np.isfinite(out.azimuth_poses).all()
    # a single straight wall: ill-conditioned along it
    wall = np.column_stack([np.linspace(-30, 40, 1400), np.full(1400, 8.0)])
    start = compose(np.array([-10.0, 0.0, 0.0]), se2_exp(np.array([4.0, 0.0, 0.0]) * 8 * 0.25))
    lone, _ = _scan(wall, twists[8], start, scans[8].timestamp_us, 8)
    poses.append(_mid(odometry.estimate(lone))[1])
    assert odometry.report()["degenerate"] == 3
    # a jump in the timestamps, backwards and then 30 s ahead: counted, the velocity found again
    back = Scan(scans[9].power, scans[9].azimuths_rad, RESOLUTION_M, scans[3].timestamp_us, Pose2D(),
                scans[3].azimuth_timestamps_us, index=9)
    poses.append(_mid(odometry.estimate(back))[1])
    ahead = Scan(scans[10].power, scans[10].azimuths_rad, RESOLUTION_M, scans[10].timestamp_us + 30_000_000, Pose2D(),
                 scans[10].azimuth_timestamps_us + 30_000_000, index=10)
    poses.append(_mid(odometry.estimate(ahead))[1])
    report = odometry.report()
    assert report["timestamp_jumps"] == 2
    poses = np.array(poses)
    assert np.isfinite(poses).all()
    steps = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    assert steps.max() < 2.5, steps            # nothing jumps: the car moves 1 m a scan


def _restamped(scan: Scan, shift_us: int) -> Scan:
    return Scan(scan.power, scan.azimuths_rad, RESOLUTION_M, scan.timestamp_us + shift_us, Pose2D(),
                scan.azimuth_timestamps_us + shift_us, index=scan.index)


@pytest.mark.parametrize("order", ["swapped", "stamped twice"])
def test_a_scan_out_of_order_is_placed_and_leaves_the_trajectory_as_it_was(order):
    """8 m/s straight. Two scans swapped (the later one arrives first), or every second scan
    stamped again with the time of the one before (a coarse clock, no azimuth times): each such
    scan is registered where it is and the scans after it are as good as in order. Measured: at
    most 1.4 cm off in order and 1.6 cm swapped; stamped twice 4.4 cm, against 4.0 cm for the same
    scans (no azimuth times) with their own stamps. Before, the swapped scans left every later
    one 2.09 m off (a scan's motion), and the stamps twice halved the distance (12 m off at the
    end)."""
    scans, truths = _drive(12, [np.array([8.0, 0.0, 0.0])] * 12)
    true_mid = np.array([truth[N_AZIMUTHS // 2] for truth in truths])
    true_mid = compose(inverse(true_mid[0]), true_mid)
    if order == "swapped":
        delivered = [*scans[:4], scans[5], scans[4], *scans[6:]]
    else:
        # no azimuth times: the same stamp on every azimuth, so no motion compensation either
        delivered = [Scan(s.power, s.azimuths_rad, RESOLUTION_M, scans[i - i % 2].timestamp_us, Pose2D(), index=i)
                     for i, s in enumerate(scans)]
        plain = [Scan(s.power, s.azimuths_rad, RESOLUTION_M, s.timestamp_us, Pose2D(), index=i)
                 for i, s in enumerate(scans)]
    odometry = _cfear()
    placed = {scan.index: _mid(odometry.estimate(scan))[1] for scan in delivered}
    estimated = np.array([placed[i] for i in range(12)])
    error = np.hypot(*(estimated[:, :2] - true_mid[:, :2]).T)
    report = odometry.report()
    assert report["out_of_order"] == (1 if order == "swapped" else 6) == report["timestamp_jumps"]
    if order == "swapped":
        assert error.max() < 0.05, error
    else:
        # against the same scans with their own times
        reference = _cfear()
        in_order = np.array([_mid(reference.estimate(scan))[1] for scan in plain])
        assert error.max() < 0.15 and np.abs(estimated[-1, 0] - in_order[-1, 0]) < 0.05, (error, estimated[-1])


@pytest.mark.parametrize("before", [1, 4])   # 1: the first scan is still waiting for the cold start
def test_cfear_state_survives_a_checkpoint(before):
    scans, _ = _drive(6, [np.array([6.0, 0.0, 0.1])] * 6)
    a = _cfear()
    for scan in scans[:before]:
        a.estimate(scan)
    b = _cfear()
    b.restore_state({k: (np.array(v) if isinstance(v, np.ndarray) else v) for k, v in a.checkpoint_state().items()})
    for scan in scans[before:]:
        np.testing.assert_array_equal(a.estimate(scan).azimuth_poses, b.estimate(scan).azimuth_poses)
    assert a.report() == b.report()


def test_cfear_parameters_are_checked():
    with pytest.raises(radarmap.ConfigError, match="surface_grid_m"):
        radarmap.check("default", overrides=["odometry.type=cfear", "odometry.surface_grid_m=0"])
    with pytest.raises(radarmap.ConfigError, match="measurement_std"):
        radarmap.check("default", overrides=["odometry.type=cfear", "odometry.measurement_std=[1, 2]"])


def test_a_run_with_cfear_reports_its_fallbacks_and_writes_its_trajectory(tmp_path):
    report = radarmap.run("default", overrides=["source.max_scans=8", "output.exporters=[]", "odometry.type=cfear",
                                               "odometry.z_min_db=20"], out=tmp_path)
    odometry = report.record["reports"]["odometry"]
    assert odometry["scans"] == 8 and odometry["cold_starts"] == 1 and odometry["degenerate"] == 0
    trajectory = read_tum(tmp_path / "trajectory.tum")
    steps = np.hypot(*np.diff(trajectory.poses[:, :2], axis=0).T)
    np.testing.assert_allclose(steps[1:], 1.25, atol=0.1)          # 5 m/s at 4 Hz, from the radar alone


@pytest.mark.slow
def test_cfear_drift_on_the_simulated_car_park():
    """The whole 246 m loop with four turns, the odometry alone on the simulator's scans.
    Measured (this change, keyframes moved again): drift 0.67 % and 1.16 deg/100 m over
    10-100 m, ATE 0.18 m (issue 13 asks 0.5 %, 0.5 deg/100 m and 0.3 m: drift not met; with these
    poses the map scores ROC AUC 0.910 against 0.952, README). The bounds are about twice the
    measured errors, and the identity's drift (no odometry) is 100 %."""
    source = build_pipeline(radarmap.read_config("default")).pipeline.source
    odometry = _cfear(min_range_m=2.5)
    stamps, estimated, truth = [], [], []
    for scan in source:
        t, true_pose = _mid(scan)
        stamps.append(t)
        truth.append(true_pose)
        estimated.append(_mid(odometry.estimate(scan))[1])
    lengths = (10.0, 20.0, 50.0, 100.0)
    reference = Trajectory(np.array(stamps), _relative_to_first(np.array(truth)))
    result = evaluate_trajectory(Trajectory(np.array(stamps), np.array(estimated)), reference, lengths_m=lengths)
    identity = evaluate_trajectory(Trajectory(np.array(stamps), np.zeros((len(stamps), 3))), reference, lengths_m=lengths)
    assert result["matched_poses"] == 198 and odometry.report()["degenerate"] == 0
    assert result["drift"]["translation_pct"] < 1.5 and result["drift"]["rotation_deg_per_100m"] < 2.5, result["drift"]
    assert result["ate"]["translation_m"]["rmse"] < 0.4
    assert identity["drift"]["translation_pct"] > 50 * result["drift"]["translation_pct"]


@pytest.mark.skipif(not OXFORD.is_dir(), reason="the real Oxford scans are not in ../shared/data/real")
def test_cfear_on_the_real_oxford_scans_from_a_cold_start(tmp_path):
    """The 11 real scans, against the dataset's ground truth, the Navtech's Doppler shift
    corrected. Measured (keyframes moved again): 9.8 cm and 0.071 deg per frame on average, at
    most 18 cm (the first pair) and 0.13 deg (without the correction 11.1 cm, 19 cm, 0.079 and
    0.20 deg; before keyframes were moved again 9.4 cm and 0.074 deg with it; issue 13 asks 8 cm
    and 15 cm: not met); the bounds below are the figures measured before with a third more."""
    common = [f"source.path={OXFORD}", "output.exporters=[]"]
    radarmap.run("oxford", overrides=[*common, "odometry.type=cfear", "odometry.doppler_s=0.049"],
                 out=tmp_path / "cfear")
    radarmap.run("oxford", overrides=common, out=tmp_path / "truth")
    est, ref = read_tum(tmp_path / "cfear" / "trajectory.tum"), read_tum(tmp_path / "truth" / "trajectory.tum")
    ref = Trajectory(ref.timestamps_s, _relative_to_first(ref.poses))
    pairs = np.column_stack([np.arange(len(ref) - 1), np.arange(1, len(ref))])
    t_err, r_err = relative_errors(est.poses, ref.poses, pairs)
    assert len(est) == 11
    assert t_err[0] < 0.24, t_err                     # the cold start: the car moves 2.4 m in it
    assert t_err.mean() < 0.13 and t_err.max() < 0.24, t_err
    assert r_err.mean() < 0.1 and r_err.max() < 0.18, r_err


def test_kiss_icp_is_an_optional_peer(monkeypatch):
    import importlib.util

    import radarmap_plugins.odometry as builtin

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "kiss_icp" else real(name, *a))
    unavailable = [c for c in builtin.radarmap_odometry() if isinstance(c, radarmap.Unavailable)]
    assert [(u.name, u.package, u.extra) for u in unavailable] == [("kiss_icp", "kiss-icp", "kiss")]


def test_kiss_icp_follows_a_straight_drive():
    pytest.importorskip("kiss_icp")
    scans, truths = _drive(10, [np.array([6.0, 0.0, 0.0])] * 10)
    odometry = radarmap.create("odometry", {"type": "kiss_icp", "z_min_db": 20.0, "min_range_m": 1.0},
                               context=BuildContext(GridSpec(), np.random.default_rng(0)))
    out = [odometry.estimate(scan) for scan in scans]
    poses = np.array([_mid(s)[1] for s in out])
    assert np.isfinite(poses).all() and all(np.isfinite(s.azimuth_poses).all() for s in out)
    assert np.allclose(poses[0], 0.0)                       # the map frame is the first scan's
    # 1.5 m a scan for nine intervals, from zero motion (measured: 13.52 m, steps 0.78 to 2.06 m)
    assert 0.7 * 13.5 < poses[-1, 0] < 1.1 * 13.5, poses[-1]
    assert odometry.report() == {"scans": 10, "empty": 0}


def test_kiss_icp_takes_its_returns_within_its_range_and_counts_a_scan_left_without():
    """The k strongest came from every range; kiss-icp then dropped those beyond max_range_m:
    they took the places of returns it would keep, and a scan whose returns all lay beyond gave
    kiss-icp an empty cloud that was not counted (the car stood still, 'empty': 0)."""
    pytest.importorskip("kiss_icp")
    scans, _ = _drive(6, [np.array([6.0, 0.0, 0.0])] * 6)
    short = radarmap.create("odometry", {"type": "kiss_icp", "z_min_db": 20.0, "min_range_m": 1.0, "max_range_m": 4.0},
                            context=BuildContext(GridSpec(), np.random.default_rng(0)))
    for scan in scans:
        short.estimate(scan)
    assert short.report() == {"scans": 6, "empty": 6}
    from radarmap_plugins.odometry import kiss

    taken = []
    real = kiss.k_strongest
    kiss.k_strongest = lambda power, ranges_m, *a: taken.append(ranges_m.max()) or real(power, ranges_m, *a)
    try:
        radarmap.create("odometry", {"type": "kiss_icp", "z_min_db": 20.0, "min_range_m": 1.0, "max_range_m": 20.0},
                        context=BuildContext(GridSpec(), np.random.default_rng(0))).estimate(scans[0])
    finally:
        kiss.k_strongest = real
    assert taken[0] < 20.0 <= scans[0].ranges_m[np.searchsorted(scans[0].ranges_m, 20.0)]


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_k_strongest_returns_equal_a_sort_of_each_azimuth(dtype):
    from radarmap_plugins.odometry.surfaces import k_strongest

    rng = np.random.default_rng(9)
    power = rng.exponential(1.0, (60, 700)).astype(dtype)
    power[:, 300:340] = np.round(rng.exponential(40.0, (60, 40)))     # equal powers: the nearer first
    power[::7, ::3] = np.nan
    power[5] = 0.0                                                     # an azimuth with nothing
    power[6, 650:] = 1e3                                               # returns at the row's end
    ranges_m = 0.2 * (np.arange(700) + 0.5)
    k, z_min_db, min_range_m = 12, 10.0, 3.0
    azimuth, bins, excess_db = k_strongest(power, ranges_m, k, z_min_db, min_range_m)
    threshold = dtype(10.0 ** (z_min_db / 10.0))
    want_azimuth, want_bins = [], []
    for a, row in enumerate(power):
        candidates = [b for b in range(700) if ranges_m[b] >= min_range_m and row[b] >= threshold]
        chosen = sorted(candidates, key=lambda b: (-row[b], b))[:k]
        want_azimuth += [a] * len(chosen)
        want_bins += chosen
    np.testing.assert_array_equal(azimuth, want_azimuth)
    np.testing.assert_array_equal(bins, want_bins)
    np.testing.assert_allclose(excess_db, 10.0 * np.log10(power[azimuth, bins].astype(float)) - z_min_db, rtol=1e-12)


def test_motion_compensation_moves_each_return_by_its_azimuths_pose():
    from radarmap_plugins.odometry.surfaces import returns_at_reference

    rng = np.random.default_rng(4)
    azimuths_rad = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
    ranges_m = 0.5 * (np.arange(300) + 0.5)
    dt_s = np.linspace(-0.125, 0.125, 400)
    a, b = rng.integers(0, 400, 2000), rng.integers(0, 300, 2000)
    r, angle = ranges_m[b], azimuths_rad[a]
    # a pure translation: each return moves by v dt, exactly
    moved = returns_at_reference(azimuths_rad, ranges_m, a, b, dt_s, np.array([8.0, -1.0, 0.0]))
    np.testing.assert_allclose(moved, np.column_stack([r * np.cos(angle) + 8.0 * dt_s[a],
                                                       r * np.sin(angle) - 1.0 * dt_s[a]]), atol=1e-12)
    # with a turn: the pose exp(dt v) applied to each return, one return at a time
    velocity = np.array([8.0, 0.3, 0.6])
    moved = returns_at_reference(azimuths_rad, ranges_m, a, b, dt_s, velocity)
    for i in range(0, 2000, 97):
        pose = se2_exp(dt_s[a[i]] * velocity)
        want = compose(pose, np.array([r[i] * math.cos(angle[i]), r[i] * math.sin(angle[i]), 0.0]))[:2]
        np.testing.assert_allclose(moved[i], want, atol=1e-12)
    np.testing.assert_array_equal(returns_at_reference(azimuths_rad, ranges_m, a, b, None, velocity),
                                  np.column_stack([r * np.cos(angle), r * np.sin(angle)]))
    # a velocity per azimuth: each return by its own azimuth's
    per_azimuth = rng.normal([6.0, 0.0, 0.0], [1.0, 0.3, 0.5], (400, 3))
    moved = returns_at_reference(azimuths_rad, ranges_m, a, b, dt_s, per_azimuth)
    for i in range(0, 2000, 97):
        pose = se2_exp(dt_s[a[i]] * per_azimuth[a[i]])
        want = compose(pose, np.array([r[i] * math.cos(angle[i]), r[i] * math.sin(angle[i]), 0.0]))[:2]
        np.testing.assert_allclose(moved[i], want, atol=1e-12)


def test_the_doppler_correction_moves_each_return_out_by_its_closing_speed():
    """A rising chirp measures a reflector closing at u m/s ``doppler_s * u`` metres nearer; the
    correction puts such returns back on their points. The truth: static points around a moving
    sensor, their closing speeds from the true ranges 1 ms before and after."""
    from radarmap_plugins.odometry.surfaces import returns_at_reference

    rng = np.random.default_rng(5)
    r = rng.uniform(5.0, 80.0, 600)
    angle = rng.uniform(-np.pi, np.pi, 600)
    points = np.column_stack([r * np.cos(angle), r * np.sin(angle)])
    velocity, doppler_s, h_s = np.array([9.0, -1.5, 0.4]), 0.049, 1e-3
    before, after = (np.hypot(*(points - se2_exp(d * velocity)[:2]).T) for d in (-h_s, h_s))
    measured = r - doppler_s * (before - after) / (2 * h_s)
    index = np.arange(600)
    corrected = returns_at_reference(angle, measured, index, index, None, velocity, doppler_s=doppler_s)
    np.testing.assert_allclose(corrected, points, atol=1e-6)
    uncorrected = returns_at_reference(angle, measured, index, index, None, velocity)
    assert np.hypot(*(uncorrected - points).T).max() > 0.4            # up to 0.049 s x 9.1 m/s
    # with the motion compensation too: corrected along the ray of the pose each azimuth was seen from
    dt_s = rng.uniform(-0.125, 0.125, 600)
    moved = returns_at_reference(angle, measured, index, index, dt_s, velocity, doppler_s=doppler_s)
    np.testing.assert_allclose(moved, compose(se2_exp(dt_s[:, None] * velocity), np.column_stack([points, angle]))[:, :2],
                               atol=1e-6)
    np.testing.assert_array_equal(returns_at_reference(angle, measured, index, index, dt_s, velocity, doppler_s=0.0),
                                  returns_at_reference(angle, measured, index, index, dt_s, velocity))


def test_cfear_corrects_the_doppler_shift_of_a_drive():
    """A drive that slows from 10 to 4 m/s and speeds up again, turning on the way, each return
    measured 0.049 s times its closing speed nearer. Measured (keyframes moved again): with
    ``doppler_s`` 0.049 the last pose is 4.9 cm from the truth, 3.0 cm per frame on average (on the
    same drive without the shift: 4.2 cm and 2.9 cm); uncorrected 9.7 cm and 4.8 cm, with the
    wrong sign 14.2 cm and 9.4 cm. Before keyframes were moved again: 4.0 and 2.8 cm (2.2 and 2.7
    without the shift), uncorrected 13.6 and 4.4 cm (this drive changes its velocity where a
    revolution begins, where the velocity to the next scan is half wrong for a keyframe's second
    half). The bounds: twice and one and a half times the corrected errors measured before; the
    uncorrected end error is 2.0 times the corrected (3.4 before)."""
    speeds = np.r_[np.linspace(10.0, 4.0, 8), np.linspace(4.0, 10.0, 8)]
    twists = [np.array([v, 0.0, 0.3 if 5 <= i < 11 else 0.0]) for i, v in enumerate(speeds)]
    scans, truths = _drive(16, twists, doppler_s=0.049)
    truth = _relative_to_first(np.array([reference_pose(s.azimuth_timestamps_us, p, s.timestamp_us)[1]
                                         for s, p in zip(scans, truths)]))
    pairs = np.column_stack([np.arange(15), np.arange(1, 16)])
    errors = {}
    for doppler_s in (0.049, 0.0):
        odometry = _cfear(doppler_s=doppler_s)
        estimated = np.array([_mid(odometry.estimate(scan))[1] for scan in scans])
        assert odometry.report()["degenerate"] == 0
        errors[doppler_s] = (np.hypot(*(estimated[-1, :2] - truth[-1, :2])), relative_errors(estimated, truth, pairs)[0])
    end_m, per_frame_m = errors[0.049]
    assert end_m < 0.08 and per_frame_m.mean() < 0.042, (end_m, per_frame_m)
    assert errors[0.0][0] > 1.5 * end_m, (errors[0.0], end_m)             # the shift matters here


def _surfaces_of(scan: Scan):
    from radarmap_plugins.odometry.surfaces import k_strongest, returns_at_reference

    azimuth, bins, excess = k_strongest(scan.power, scan.ranges_m, 12, 20.0, 1.0)
    points = returns_at_reference(scan.azimuths_rad, scan.ranges_m, azimuth, bins, None, np.zeros(3))
    return points, 1.0 + excess


def test_surface_points_equal_the_k_d_tree_reference():
    from reference.surfaces import surface_points_reference

    from radarmap_plugins.odometry.surfaces import surface_points

    scans, _ = _drive(2, [np.array([5.0, 0.0, 0.2])] * 2)
    rng = np.random.default_rng(3)
    points, weights = _surfaces_of(scans[1])
    for grid_m, jitter in ((3.0, 0.0), (1.0, 0.05), (2.5, 0.2)):
        moved = points + rng.normal(0.0, jitter, points.shape)
        ours, reference = surface_points(moved, weights, grid_m), surface_points_reference(moved, weights, grid_m)
        assert len(ours) == len(reference) > 20
        for field in ("points", "normals", "weights"):
            np.testing.assert_allclose(getattr(ours, field), getattr(reference, field), rtol=1e-9, atol=1e-9)


def test_the_compiled_registration_equals_the_numpy_reference():
    from reference.registration import register_reference
    from scipy.spatial import cKDTree

    from radarmap_plugins.odometry.registration import register
    from radarmap_plugins.odometry.surfaces import surface_points

    scans, _ = _drive(2, [np.array([6.0, 0.0, 0.3])] * 2)
    source = surface_points(*_surfaces_of(scans[1]), 3.0)
    target = surface_points(*_surfaces_of(scans[0]), 3.0)
    for point_to_point in (False, True):
        for initial in (np.zeros(3), np.array([1.0, 0.2, 0.05])):
            ours = register(source, target, initial, (6.0, 3.0), loss_scale_m=0.2, point_to_point=point_to_point)
            reference = register_reference(source, target, cKDTree(target.points), initial, (6.0, 3.0),
                                           loss_scale_m=0.2, point_to_point=point_to_point, tolerance=1e-5)
            np.testing.assert_allclose(ours.pose, reference.pose, atol=1e-9)
            assert ours.associations == reference.associations > 20
            assert ours.support == pytest.approx(reference.support, rel=1e-9)
            assert ours.condition == pytest.approx(reference.condition, rel=1e-6)


def _brute_force_associations(sp, sn, tp, tn, pose, radius_m):
    """Every pair compared: the nearest target point below the radius, ties to the lower index."""
    from radarmap_plugins.odometry.registration_kernels import SIMILAR_NORMALS

    c, s = math.cos(pose[2]), math.sin(pose[2])
    moved = sp @ np.array([[c, s], [-s, c]]) + pose[:2]
    normals = sn @ np.array([[c, s], [-s, c]])
    src, tgt = [], []
    with np.errstate(invalid="ignore", over="ignore"):
        for i, point in enumerate(moved):
            d2 = np.sum((point - tp) ** 2, axis=1)
            d2[~np.isfinite(d2)] = np.inf
            j = int(np.argmin(d2))
            if d2[j] < radius_m * radius_m and abs(normals[i] @ tn[j]) >= SIMILAR_NORMALS:
                src.append(i)
                tgt.append(j)
    return np.array(src, dtype=np.int64), np.array(tgt, dtype=np.int64)


@pytest.mark.parametrize("case", ["dense", "ties", "spread", "non-finite", "beyond floats"])
def test_the_bucketed_associations_equal_every_pair_compared(case):
    from radarmap_plugins.odometry.registration_kernels import _associate, _buckets

    rng = np.random.default_rng(5)
    tp = rng.uniform(-80.0, 80.0, (3000, 2))
    sp = rng.uniform(-85.0, 85.0, (800, 2))
    if case == "ties":
        # repeated target points, and scan points exactly one radius from a target point
        tp = np.concatenate([tp[:1000], tp[:1000], np.round(tp[1000:1500])])
        sp = np.concatenate([tp[:300] + rng.normal(0.0, 1.0, (300, 2)), np.round(sp[:300]) + [3.0, 0.0]])
    elif case == "spread":
        # a few points kilometres apart: the buckets are made larger than the radius
        tp = np.concatenate([tp[:20], rng.uniform(-5e4, 5e4, (20, 2))])
        sp = np.concatenate([sp, tp[20:] + rng.normal(0.0, 2.0, (20, 2))])
    elif case == "beyond floats":
        # spans that overflow a float: one bucket, searched whole
        tp = np.concatenate([tp, [[1e308, -1e308], [-1e308, 1e308]]])
    elif case == "non-finite":
        tp[::97] = np.nan
        tp[5] = [np.inf, 0.0]
        sp[::53] = np.nan
        sp[7] = [1e300, -1e300]
    normal = lambda n: (lambda a: np.column_stack([np.cos(a), np.sin(a)]))(rng.uniform(0, np.pi, n))  # noqa: E731
    tn, sn = normal(len(tp)), normal(len(sp))
    for pose in (np.zeros(3), np.array([2.5, -1.0, 0.3])):
        for radius_m in (3.0, 6.0):
            grid = _buckets(tp, 6.0 * (1.0 + 1e-9))
            src, tgt = np.empty(len(sp), np.int64), np.empty(len(sp), np.int64)
            count = _associate(sp, sn, tp, tn, pose, radius_m, src, tgt, grid)
            want_src, want_tgt = _brute_force_associations(sp, sn, tp, tn, pose, radius_m)
            assert count == len(want_src) > 0
            np.testing.assert_array_equal(src[:count], want_src)
            np.testing.assert_array_equal(tgt[:count], want_tgt)


def test_move_truth_puts_the_truth_in_the_maps_frame():
    from radarmap.mapio import move_truth
    from radarmap.types import GroundTruth

    grid = GridSpec(resolution_m=0.5, size_m=(10.0, 10.0), origin_m=(-5.0, -5.0))
    occupied = np.zeros(grid.shape, bool)
    occupied[10, 14] = True                      # the cell centred at (2.25, 0.25)
    truth = GroundTruth(grid, occupied, np.ones(grid.shape, bool))
    # a map frame 1 m ahead along x: the object is 1 m nearer in it
    ahead = move_truth(truth, np.array([1.0, 0.0, 0.0]), grid)
    assert list(zip(*np.nonzero(ahead.occupied))) == [(10, 12)]
    # a map frame turned a quarter turn: (2.25, 0.25) is at (0.25, -2.25) in it
    moved = move_truth(truth, np.array([0.0, 0.0, np.pi / 2]), grid)
    assert list(zip(*np.nonzero(moved.occupied))) == [(5, 10)]
    # cells whose centre leaves the truth's extent (the last metre along x) are not scored
    assert not ahead.scorable[:, 18:].any() and ahead.scorable[:, :18].all()
    assert move_truth(truth, np.zeros(3), grid).scorable.all()


def test_a_keyframe_is_moved_again_once_the_scan_after_it_is_registered():
    """A turn begins half-way through a keyframe's revolution: the velocity it was registered
    with (straight) is wrong for its second half until the next scan's pose gives the velocity
    after it. Measured (this change): its surface points lie 9.9 cm from the walls on average
    moved again, 34.9 cm as first moved (6.4 cm on the same drive without the turn)."""
    from scipy.spatial import cKDTree

    straight, turning = np.array([8.0, 0.0, 0.0]), np.array([8.0, 0.0, 0.8])
    scans, truths = _drive(8, [straight] * 7 + [turning], second_halves={6: turning})
    first_mid = _mid(Scan(scans[0].power, scans[0].azimuths_rad, scans[0].resolution_m, scans[0].timestamp_us,
                          Pose2D(), scans[0].azimuth_timestamps_us, truths[0]))[1]
    walls = cKDTree(_room())
    mean_m = {}
    for again in (True, False):
        odometry = _cfear(keyframe_recompensation=again)
        for scan in scans:
            odometry.estimate(scan)
        assert odometry.report()["keyframes"] == 8          # 2 m a scan: every scan a keyframe
        keyframe = odometry._keyframes[-2]                   # the turning scan's, in the map frame
        in_world = compose(first_mid, np.column_stack([keyframe.points, np.zeros(len(keyframe))]))[:, :2]
        mean_m[again] = float(walls.query(in_world)[0].mean())
    assert mean_m[True] < 0.13 and mean_m[False] > 0.25, mean_m


def test_cfear_starts_again_when_its_first_scan_saw_too_little():
    """A first scan that sees one short wall (too few surface points for a cold start): the
    scans after it start again from each other, not from that scan forever."""
    scans, _ = _drive(10, [np.array([4.0, 0.0, 0.0])] * 10)
    stub = np.column_stack([np.linspace(5.0, 11.0, 120), np.full(120, 3.0)])
    first, _ = _scan(stub, np.array([4.0, 0.0, 0.0]), np.array([-10.0, 0.0, 0.0]), scans[0].timestamp_us, 0)
    odometry = _cfear()
    poses = np.array([_mid(odometry.estimate(scan))[1] for scan in [first, *scans[1:]]])
    steps = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    assert odometry.report()["cold_starts"] == 1
    np.testing.assert_allclose(steps[2:], 1.0, atol=0.1)         # 4 m/s at 4 Hz, found again


def test_kiss_icp_takes_scans_without_azimuth_times_and_refuses_to_resume():
    pytest.importorskip("kiss_icp")
    scans, _ = _drive(4, [np.array([4.0, 0.0, 0.0])] * 4)
    odometry = radarmap.create("odometry", {"type": "kiss_icp", "z_min_db": 20.0, "min_range_m": 1.0},
                               context=BuildContext(GridSpec(), np.random.default_rng(0)))
    for scan in scans:         # kiss-icp's deskewing would divide by zero on equal stamps
        out = odometry.estimate(Scan(scan.power, scan.azimuths_rad, scan.resolution_m, scan.timestamp_us, Pose2D(),
                                     index=scan.index))
        assert np.isfinite(out.pose.as_array()).all()
    with pytest.raises(radarmap.DataError, match="cannot resume"):
        odometry.restore_state(odometry.checkpoint_state())


def test_a_run_with_kiss_icp_is_refused_checkpoints_before_any_scan(tmp_path, capsys):
    """It was refused only at the resume, whose message sent the user to run again, where the
    folder's checkpoint sent them back to the resume."""
    pytest.importorskip("kiss_icp")
    from radarmap.cli import main

    argv = ["run", "default", "--quiet", "--set", "odometry.type=kiss_icp", "--set", "source.n_scans=3",
            "--out", str(tmp_path / "out")]
    assert main([*argv, "--checkpoint-every", "1"]) == 1
    assert ("checkpoint_every: odometry kiss_icp cannot resume a run: kiss-icp's map lives in its C++ core, which is "
            "not saved; run without checkpoints") in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert main(argv) == 0
    assert isinstance(radarmap.create("odometry", "kiss_icp"), radarmap.CannotResume)


def _noise(scan: Scan) -> Scan:
    """The scan with its power replaced by noise of the same scale as its returns (a scan the
    radar's receiver broke)."""
    broken = copy.copy(scan)
    object.__setattr__(broken, "power", np.random.default_rng(scan.index).exponential(1e3, scan.power.shape))
    return broken


@pytest.mark.parametrize("twist", [(6.0, 0.0, 0.0), (3.0, 0.0, 0.0), (10.0, 0.0, 0.0), (6.0, 0.0, 0.3)],
                         ids=["6 m/s", "3 m/s", "10 m/s", "6 m/s turning"])
@pytest.mark.parametrize("clock", ["one scan stamped 30 s ahead", "the clock set back 60 s",
                                   "noise at the reset", "noise after the reset"])
def test_cfear_recovers_from_a_glitch_or_a_reset_of_the_clock(clock, twist):
    """One scan's stamp 30 s ahead (a glitch), or every stamp from scan 6 on 60 s earlier (the
    clock set back): each scan more than ``max_gap_s`` from the one before is searched for, its
    returns moved with the velocity held before the jump, the keyframes kept, and the velocity
    measured again from the next normal step. A registration without a velocity to gate it (at
    the jump, and the cold start after it) is taken only where it agrees with the keyframes at
    least half as well as the last one taken: a scan of noise at the reset, or after it, is
    degenerate and the state stays at the last scan registered. Measured, every scan within
    1.8-2.5 cm of the truth (the same drives without a jump: 2.0-2.5 cm), with noise after the
    reset within 3.0 cm; the noise scan at the reset itself is a scan's motion off (its time says
    nothing), the others within 2.5 cm. Before, every scan after the jump counted as out of
    order and froze the odometry (after the reset each was placed 364 m behind); and a first
    version of this change kept 3-43 cm offsets after the jump, and lost the map (49 m) to a
    noise scan after it."""
    scans, truths = _drive(16, [np.array(twist)] * 16)
    true_mid = np.array([truth[N_AZIMUTHS // 2] for truth in truths])
    true_mid = compose(inverse(true_mid[0]), true_mid)
    if clock.startswith("one scan"):
        delivered, jumps = [*scans[:5], _restamped(scans[5], 30_000_000), *scans[6:]], 2
    else:
        delivered, jumps = [*scans[:6], *(_restamped(s, -60_000_000) for s in scans[6:])], 1
    noisy = {"noise at the reset": 6, "noise after the reset": 7}.get(clock)
    if noisy is not None:
        delivered[noisy] = _noise(delivered[noisy])
        jumps += noisy == 6                 # the scan after a noise scan at the reset is a jump again
    odometry = _cfear()
    estimated = np.array([_mid(odometry.estimate(scan))[1] for scan in delivered])
    error = np.hypot(*(estimated[:, :2] - true_mid[:, :2]).T)
    report = odometry.report()
    assert report["timestamp_jumps"] == jumps and report["out_of_order"] == 0
    assert report["degenerate"] == (noisy is not None)
    assert np.isfinite(estimated).all()
    kept = np.ones(len(error), dtype=bool)
    if noisy == 6:
        kept[6] = False
        assert error[6] == pytest.approx(np.hypot(*(true_mid[6, :2] - true_mid[5, :2])), abs=0.05)
    assert error[kept].max() < 0.05, error
    assert np.allclose(report["velocity"], twist, atol=0.1), report["velocity"]
