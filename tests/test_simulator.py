"""The simulator's sensor model against closed forms, brute force and Monte Carlo."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import radarmap
from radarmap import BuildContext, GridSpec
from radarmap.geometry import wrap_angle
from radarmap_plugins.sources import radar_model
from radarmap_plugins.sources.radar_model import OPAQUE, ObjectArrays
from radarmap_plugins.sources.scenes import Path2D, filleted_loop, rasterize, rounded_rectangle, town


def objects(*specs) -> ObjectArrays:
    """Objects from (kind, x, y, size, snr_db, attenuation) tuples; size is a radius or (hx, hy, yaw)."""
    box = [s[0] == "box" for s in specs]
    return ObjectArrays(
        is_box=np.array(box),
        centre_m=np.array([(s[1], s[2]) for s in specs], float),
        radius_m=np.array([0.0 if b else s[3] for s, b in zip(specs, box)]),
        half_size_m=np.array([s[3][:2] if b else (0.0, 0.0) for s, b in zip(specs, box)], float),
        yaw_rad=np.array([s[3][2] if b else 0.0 for s, b in zip(specs, box)]),
        snr=10 ** (np.array([s[4] for s in specs]) / 10),
        attenuation_db_per_m=np.array([s[5] for s in specs], float),
        multipath=np.array([True] * len(specs)),
    )


def test_ray_intervals_match_dense_sampling():
    rng = np.random.default_rng(0)
    scene = objects(("circle", 5.0, 1.0, 1.5, 10, OPAQUE), ("box", -3.0, 4.0, (2.0, 0.5, 0.6), 10, OPAQUE),
                    ("circle", 0.0, 0.0, 0.8, 10, 1.0))
    origins = rng.uniform(-6, 6, (200, 2))
    angles = rng.uniform(-math.pi, math.pi, 200)
    directions = np.column_stack([np.cos(angles), np.sin(angles)])
    t_in, t_out = radar_model.ray_intervals(origins, directions, scene)
    t = np.arange(0.0, 20.0, 1e-3)
    points = origins[:, None, :] + t[None, :, None] * directions[:, None, :]
    for j in range(3):
        rel = points - scene.centre_m[j]
        if scene.is_box[j]:
            c, s = math.cos(scene.yaw_rad[j]), math.sin(scene.yaw_rad[j])
            u, v = c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]
            inside = (np.abs(u) <= scene.half_size_m[j, 0]) & (np.abs(v) <= scene.half_size_m[j, 1])
        else:
            inside = np.hypot(rel[..., 0], rel[..., 1]) <= scene.radius_m[j]
        hit = inside.any(axis=1)
        assert np.array_equal(hit, np.isfinite(t_in[:, j]))
        first = np.argmax(inside, axis=1)
        last = inside.shape[1] - 1 - np.argmax(inside[:, ::-1], axis=1)
        np.testing.assert_allclose(t_in[hit, j], t[first[hit]], atol=2e-3)
        np.testing.assert_allclose(t_out[hit, j], t[last[hit]], atol=2e-3)


def profile(scene, n_bins=200, resolution=0.1):
    origin, direction = np.zeros((1, 2)), np.array([[1.0, 0.0]])
    t_in, t_out = radar_model.ray_intervals(origin, direction, scene)
    return radar_model.ray_snr_profiles(t_in, t_out, scene, n_bins, resolution)


def test_opaque_objects_return_from_their_surface_and_hide_what_is_behind():
    snr, ghost_range, ghost_snr = profile(objects(("box", 5.0, 0.0, (0.5, 1.0, 0.0), 20, OPAQUE),
                                                  ("box", 12.0, 0.0, (0.5, 1.0, 0.0), 20, OPAQUE)))
    assert np.flatnonzero(snr[0]).tolist() == [45]          # the face at 4.5 m, bin 45
    assert snr[0, 45] == pytest.approx(100.0)
    assert ghost_range[0] == pytest.approx(4.5) and ghost_snr[0] == pytest.approx(100.0)


def test_foliage_returns_from_its_volume_and_attenuates_what_is_behind():
    loss, depth = 3.0, 2.0       # dB per metre, metres of foliage
    snr, _, _ = profile(objects(("box", 3.0, 0.0, (depth / 2, 1.0, 0.0), 10, loss),
                                ("box", 10.0, 0.0, (0.5, 1.0, 0.0), 20, OPAQUE)))
    inside = snr[0, 20:40]
    centres = (np.arange(20, 40) + 0.5) * 0.1
    np.testing.assert_allclose(inside, 10.0 * 10 ** (-loss * (centres - 2.0) / 10), rtol=1e-9)
    assert snr[0, 95] == pytest.approx(100.0 * 10 ** (-loss * depth / 10))
    assert snr[0, 40:95].sum() == 0 and snr[0, 96:].sum() == 0


def test_multipath_ghost_at_twice_the_range():
    snr = np.zeros((2, 100))
    ghosted = radar_model.add_multipath(snr, np.array([10.0, 30.0]), np.array([50.0, 50.0]), 10.0, 0.5)
    assert np.flatnonzero(ghosted[0]).tolist() == [40] and ghosted[0, 40] == pytest.approx(5.0)
    assert ghosted[1].sum() == 0              # 60 m is beyond the 50 m of the scan


def test_beam_weights_sum_to_one_and_follow_the_pattern():
    offsets, weights = radar_model.beam_offsets(math.radians(2.0), 5)
    assert weights.sum() == pytest.approx(1.0)
    # the two-way pattern is half its peak at half the 3 dB width
    assert weights[0] / weights[2] == pytest.approx(0.25)
    assert offsets[0] == pytest.approx(-math.radians(1.0))


def test_drawn_power_is_exponential_with_mean_noise_times_one_plus_snr():
    rng = np.random.default_rng(7)
    snr = np.zeros((1, 40))
    snr[0, 10], snr[0, 25] = 100.0, 10.0
    expected = radar_model.expected_snr(snr, 1.0)
    kernel = radar_model.spread_kernel(1.0)
    assert expected[0, 11] == pytest.approx(100.0 * kernel[len(kernel) // 2 + 1] ** 2)
    n = 20_000
    power = np.concatenate([radar_model.draw_power(np.repeat(snr, 100, axis=0), 3.0, 1.0, rng)
                            for _ in range(n // 100)])
    mean = 3.0 * (1 + expected[0])
    # exponential: the sample mean has standard error mean / sqrt(n)
    assert np.all(np.abs(power.mean(axis=0) - mean) <= 4 * mean / math.sqrt(n))
    # and the tail is exponential: P(x > 3 mean) = exp(-3) in every bin
    tail = (power > 3 * mean).mean(axis=0)
    p = math.exp(-3)
    assert np.all(np.abs(tail - p) <= 4 * math.sqrt(p * (1 - p) / n))


def make_source(**params):
    context = BuildContext(grid=GridSpec(), rng=np.random.default_rng(params.pop("seed", 0)))
    return radarmap.create("source", {"type": "simulator", **params}, context=context)


def test_single_bearing_scene_is_the_papers_experiment():
    source = make_source(scene="single_bearing")
    p = source.params
    assert (p.n_azimuths, p.n_bins, p.resolution_m, p.n_scans) == (1, 800, 0.25, 5)
    snr = source.mean_snr(np.zeros((1, 3)))[0]
    # the post (47 m, bin 188) blocks the beam's central sub-ray only; the wall (135 m, bin 540)
    # returns through the others; the post's ghost is at 94 m (bin 376), 6 dB down
    centre = radar_model.beam_offsets(math.radians(p.beamwidth_deg), p.beam_rays)[1][p.beam_rays // 2]
    assert snr[188] == pytest.approx(10 ** 2.1 * centre, rel=1e-9)
    assert snr[540] == pytest.approx(10 ** 2.6 * (1 - centre), rel=1e-9)
    assert snr[376] == pytest.approx(snr[188] * 10 ** -0.6, rel=1e-9)
    assert set(np.flatnonzero(snr > 1.0).tolist()) - set(range(30)) == {188, 376, 540}
    assert snr[0] > 10
    scans = list(source)
    assert len(scans) == 5 and scans[0].power.shape == (1, 800) and scans[0].azimuth_poses is None


def test_scans_are_reproducible_and_seeded():
    a = [s.power for s in make_source(n_scans=2, seed=1)]
    source = make_source(n_scans=2, seed=1)
    b, c = [s.power for s in source], [s.power for s in source]
    d = [s.power for s in make_source(n_scans=2, seed=2)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b)) and all(np.array_equal(x, y) for x, y in zip(b, c))
    assert not np.array_equal(a[0], d[0])


def test_carpark_motion_and_map_frame():
    source = make_source(n_scans=3)
    scans = list(source)
    first = scans[0].poses_per_azimuth()
    np.testing.assert_allclose(first[0], 0.0, atol=1e-12)          # map frame = first azimuth's sensor frame
    # 5 m/s for a quarter-second revolution: 1.25 m per scan, evenly spread over the azimuths
    np.testing.assert_allclose(first[-1, 0], 1.25 * 399 / 400, atol=1e-9)
    assert np.all(np.diff(scans[0].azimuth_timestamps_us) == 625)
    np.testing.assert_allclose(scans[2].pose.x_m, 2.5, atol=1e-9)


def test_path_poses_are_continuous_around_the_loop():
    path: Path2D = rounded_rectangle(0.0, 0.0, 95.0, 33.0, 5.0)
    assert path.length_m == pytest.approx(2 * 85 + 2 * 23 + 2 * math.pi * 5)
    s = np.linspace(0, path.length_m, 20001)
    poses = path.poses(s)
    step = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
    np.testing.assert_allclose(step, s[1] - s[0], rtol=1e-6)
    turn = np.abs((np.diff(poses[:, 2]) + math.pi) % (2 * math.pi) - math.pi)
    assert turn.max() <= (s[1] - s[0]) / 5.0 * (1 + 1e-6)          # curvature at most 1 / radius


def test_ground_truth_rasterisation():
    scene = objects(("box", 2.0, 1.0, (1.0, 0.5, 0.3), 20, OPAQUE), ("circle", -2.0, -1.0, 0.1, 20, OPAQUE),
                    ("circle", -2.0, 2.0, 1.0, 5, 2.0))
    grid = GridSpec(resolution_m=0.1, size_m=(8.0, 6.0))
    occupied, scorable = rasterize(scene, grid, supersample=8)
    # the cells of a 2 m x 1 m box cover at least its area and at most its area plus a cell rim
    box_cells = occupied[:, 45:].sum() * 0.01
    perimeter = 2 * (2.0 + 1.0)
    assert 2.0 <= box_cells <= 2.0 + perimeter * 0.1 * 1.5
    assert occupied[18:22, 18:22].sum() >= 4                       # the lamp post of radius 0.1 m
    assert not scorable[occupied].all() and not scorable[40, 60]   # the box's inside cannot be seen
    assert scorable[50, 20]                                        # foliage is penetrable: all scorable
    source = make_source()
    truth = source.ground_truth(GridSpec(resolution_m=0.25, size_m=(145.0, 85.0), origin_m=(-25.0, -30.0)))
    assert 0.02 < truth.occupied.mean() < 0.1 and truth.scorable.mean() > 0.97


def test_weibull_clutter_and_envelope_output():
    source = make_source(scene="single_bearing", n_azimuths=2000, n_scans=1, clutter="weibull", clutter_shape=0.6,
                         leakage_snr_db=None, beam_rays=1)
    scan = next(iter(source))
    noise_only = scan.power[:, 600:780]          # beyond the 135 m wall: no return reaches there
    fitted = radarmap.create("noise_model", {"type": "weibull", "shape": None}).goodness_of_fit(noise_only)
    assert fitted["shape"] == pytest.approx(0.6, abs=4 * 0.78 * 0.6 / math.sqrt(20_000))
    # mean power as configured: 10 dB; the sample mean's standard error from the sample itself
    assert noise_only.mean() == pytest.approx(10.0, abs=4 * noise_only.std() / math.sqrt(noise_only.size))
    envelope = next(iter(make_source(scene="single_bearing", n_scans=1, output="envelope")))
    power = next(iter(make_source(scene="single_bearing", n_scans=1)))
    np.testing.assert_allclose(envelope.power ** 2, power.power, rtol=1e-12)


def test_a_wall_filling_the_beam_ghosts_at_the_configured_loss():
    source = make_source(scene="single_bearing", leakage_snr_db=None, multipath_loss_db=10.0)
    source._objects = objects(("box", 30.25, 0.0, (0.25, 20.0, 0.0), 30, OPAQUE))   # every sub-ray hits it
    snr = source.mean_snr(np.zeros((1, 3)))[0]
    assert snr[120] == pytest.approx(1000.0) and snr[240] == pytest.approx(100.0)  # 30 m, and 60 m 10 dB down
    assert np.count_nonzero(snr) == 2


def test_a_filleted_loop_in_a_lane_is_closed_and_turns_on_its_arcs():
    square = np.array([(0.0, 0.0), (50.0, 0.0), (50.0, 30.0), (0.0, 30.0)])
    path = filleted_loop(square, radius_m=5.0, lane_offset_m=2.0)
    # counter-clockwise with the lane on the left: a rectangle 4 m smaller each way, corners rounded
    assert path.length_m == pytest.approx(2 * (46 + 26) - 4 * 2 * 5.0 + 2 * math.pi * 5.0)
    np.testing.assert_allclose(path.poses(np.array([0.0]))[0], (7.0, 2.0, 0.0), atol=1e-12)
    with pytest.raises(ValueError, match="too short"):
        filleted_loop(square, radius_m=20.0)


def town_poses(step_m: float) -> tuple[np.ndarray, np.ndarray]:
    path = town().path
    s = np.arange(0.0, path.length_m + step_m / 2, step_m)
    return s, path.poses(s)


def test_the_town_drive_is_a_closed_loop_of_over_two_kilometres_turning_both_ways():
    path = town().path
    assert path.length_m >= 2000.0
    ends = path.poses(np.array([0.0, path.length_m - 1e-9]))
    np.testing.assert_allclose(ends[1, :2], ends[0, :2], atol=1e-6)
    assert abs(wrap_angle(ends[1, 2] - ends[0, 2])) < 1e-9
    _, poses = town_poses(0.5)
    step = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
    assert step.max() <= 0.5 * (1 + 1e-9)                              # no jumps in position
    tightest = min(seg[2] for seg in path.segments if seg[0] == "arc")
    assert np.abs(wrap_angle(np.diff(poses[:, 2]))).max() <= 0.5 / tightest * (1 + 1e-6)
    sweeps = np.array([seg[4] for seg in path.segments if seg[0] == "arc"])
    assert (sweeps > 0).sum() >= 3 and (sweeps < 0).sum() >= 3        # left and right turns


def test_the_town_drive_comes_back_along_a_street_it_drove_before():
    s, poses = town_poses(2.0)
    gap = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
    apart = np.abs(s[:, None] - s[None, :]) > 200.0
    apart &= np.abs(s[:, None] - s[None, :]) < s[-1] - 200.0            # far apart along the loop
    revisited = (gap < 1.01) & apart                                     # within half a step
    assert revisited.any(axis=1).sum() * 2.0 >= 200.0                  # 200 m driven twice


def test_the_town_leaves_the_vehicle_a_clear_corridor():
    from scipy.spatial import cKDTree

    scene = town()
    objects = scene.arrays()
    _, poses = town_poses(0.25)
    half_width = 1.5
    near = cKDTree(poses[:, :2]).query_ball_point(objects.centre_m, objects.bounding_radius_m + half_width)
    obj = np.repeat(np.arange(len(objects)), [len(n) for n in near])
    rel = poses[np.concatenate(near).astype(int), :2] - objects.centre_m[obj]
    c, s = np.cos(objects.yaw_rad[obj]), np.sin(objects.yaw_rad[obj])
    outside = np.maximum(np.abs(np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]]))
                         - objects.half_size_m[obj], 0.0)
    clearance = np.where(objects.is_box[obj], np.hypot(outside[:, 0], outside[:, 1]),
                         np.hypot(rel[:, 0], rel[:, 1]) - objects.radius_m[obj])
    assert clearance.size == 0 or clearance.min() > half_width
    labels = {o.label for o in scene.objects}
    assert labels == {"building", "car", "tree", "lamp_post"} and len(objects) > 1000


def test_the_town_is_built_the_same_every_time():
    a, b = town(), town()
    assert a.objects == b.objects and a.path == b.path and a.defaults == b.defaults


def test_the_town_defaults_drive_the_loop_once_in_minutes():
    p = make_source(scene="town").params
    assert (p.speed_mps, p.scan_rate_hz, p.n_azimuths, p.leakage_snr_db) == (10.0, 4.0, 400, None)
    assert 100.0 <= p.n_bins * p.resolution_m <= 125.0
    step = p.speed_mps / p.scan_rate_hz
    assert p.n_scans * step >= town().path.length_m > (p.n_scans - 1) * step
    assert make_source().params.speed_mps == 5.0 and make_source(scene="single_bearing").params.speed_mps == 5.0


def traced_against_everything(source, world_poses: np.ndarray) -> np.ndarray:
    """``SimulatorSource.mean_snr`` without culling: every ray traced against every object."""
    p = source.params
    offsets, weights = radar_model.beam_offsets(math.radians(p.beamwidth_deg), p.beam_rays)
    heading = (world_poses[:, 2] + source.azimuths_rad)[:, None] + offsets
    origins = np.repeat(world_poses[:, :2], offsets.size, axis=0)
    directions = np.column_stack([np.cos(heading).ravel(), np.sin(heading).ravel()])
    t_in, t_out = radar_model.ray_intervals(origins, directions, source._objects)
    snr, ghost_range, ghost_snr = radar_model.ray_snr_profiles(t_in, t_out, source._objects, p.n_bins, p.resolution_m)
    if p.multipath_loss_db is not None:
        snr = radar_model.add_multipath(snr, ghost_range, ghost_snr, p.multipath_loss_db, p.resolution_m)
    snr = np.einsum("asb,s->ab", snr.reshape(p.n_azimuths, offsets.size, p.n_bins), weights)
    if p.leakage_snr_db is not None:
        snr = snr + radar_model.leakage_snr((np.arange(p.n_bins) + 0.5) * p.resolution_m, p.leakage_snr_db)
    return snr


@pytest.mark.parametrize("scene, params, scans", [
    ("carpark", {}, [0, 37]),
    ("town", {"n_azimuths": 40}, [106, 209, 700]),      # a left turn, a right turn, a street driven again
])
def test_culling_objects_out_of_view_changes_no_bin(scene, params, scans):
    source = make_source(scene=scene, **params)
    for index in scans:
        world = source._world_poses(source.azimuth_times_s(index))
        culled = source.mean_snr(world)
        assert culled.any()
        np.testing.assert_allclose(culled, traced_against_everything(source, world), rtol=1e-12, atol=0.0)


def test_objects_in_view_keeps_every_object_a_ray_meets_within_range():
    rng = np.random.default_rng(3)
    n = 400
    scene = objects(*[("box", *rng.uniform(-60, 60, 2), (*rng.uniform(0.1, 8.0, 2), rng.uniform(-3, 3)), 20, OPAQUE)
                      if rng.random() < 0.5 else ("circle", *rng.uniform(-60, 60, 2), rng.uniform(0.1, 3.0), 8, 2.0)
                      for _ in range(n)])
    origins = rng.uniform(-1.0, 1.0, (300, 2))
    headings = np.sort(rng.uniform(-math.pi, math.pi, 300)).reshape(30, 10)     # 30 bundles of 10 rays
    keep = radar_model.objects_in_view(scene, origins, headings, 40.0)
    directions = np.column_stack([np.cos(headings.ravel()), np.sin(headings.ravel())])
    t_in, _ = radar_model.ray_intervals(origins, directions, scene)
    met = (t_in < 40.0).reshape(30, 10, n).any(axis=1)
    assert met.any() and not (met & ~keep).any() and keep.sum() < 0.5 * keep.size
    candidates = radar_model.candidate_lists(keep)
    assert candidates.shape == (30, keep.sum(axis=1).max())
    assert all(set(row[row >= 0]) == set(np.flatnonzero(k)) for row, k in zip(candidates, keep))


def test_town_scans_see_buildings_along_the_drive():
    source = make_source(scene="town")
    indices = np.linspace(0, source.params.n_scans - 1, 8).astype(int)
    strongest = [source.mean_snr(source._world_poses(source.azimuth_times_s(i))).max() for i in indices]
    # above any car (25 dB at most): a building wall fills the beam
    assert sum(s > 10 ** 2.6 for s in strongest) >= 6


def test_town_ground_truth_covers_the_town():
    source = make_source(scene="town")
    grid = source.truth_grid(0.5)
    assert grid.size_m[0] > 700.0 and grid.size_m[1] > 390.0
    truth = source.ground_truth(grid)
    assert 0.1 < truth.occupied.mean() < 0.5 and 0.5 < truth.scorable.mean() < 1.0


@pytest.mark.parametrize("override, message", [
    ({"scan_rate_hz": 1.5e6}, "scan_rate_hz: must be in [0.001, 1e+06]"),
    ({"scan_rate_hz": 1e-14}, "scan_rate_hz: must be in [0.001, 1e+06]"),
    ({"scan_rate_hz": 3000.0}, "scan_rate_hz: at most 2500 Hz for 400 azimuths (a microsecond an azimuth"),
    ({"leakage_snr_db": 4000.0}, "leakage_snr_db: must be in [-300, 300]"),
    ({"multipath_loss_db": -4000.0}, "multipath_loss_db: must be in [-300, 300]"),
    ({"quantize_db_per_count": 1e9}, "quantize_db_per_count: must be in (0, 10]"),
])
def test_rates_and_powers_the_simulator_cannot_give_are_config_errors(override, message):
    """Before: a rate of 1e12 Hz stamped every scan alike and 1e-14 Hz overflowed the stamps;
    4000 dB of leakage or of multipath loss ended the first scan in an OverflowError; a
    quantisation of 1e9 dB a count made every bin 1."""
    with pytest.raises(radarmap.ConfigError, match=re.escape(message)):
        radarmap.create("source", {"type": "simulator", **override})


@pytest.mark.parametrize("noise_power_db", ["-30", "150"])
def test_simulate_refuses_a_noise_power_its_counts_cannot_hold(tmp_path, capsys, noise_power_db):
    """8-bit counts of 0.5 dB hold 0 to 127.5 dB: a noise power of -30 dB wrote a log of zeros,
    150 dB one of 255s, without a word."""
    from radarmap.cli import main

    assert main(["simulate", "--out", str(tmp_path / "log"), "--set", "n_scans=2", "--set", "n_azimuths=20",
                 "--set", f"noise_power_db={noise_power_db}"]) == 1
    assert ("--set noise_power_db: the log's 8-bit counts of 0.5 dB hold 0 to 127.5 dB; expected a noise power in "
            f"[0, 127.5) dB, got {float(noise_power_db):g}") in capsys.readouterr().err
    assert not (tmp_path / "log").exists()
