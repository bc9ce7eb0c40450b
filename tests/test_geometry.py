"""SE(2) algebra, pose interpolation and the polar-to-grid projection (method.md section 6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import make_scan
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from radarmap import Detections, GridSpec, Likelihoods, Pose2D
from radarmap.geometry import AzimuthLookup, compose, interpolate_poses, inverse, se2_exp, se2_log
from radarmap.projection import project_to_grid

finite = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-math.pi + 1e-6, math.pi - 1e-6, allow_nan=False)
poses = st.tuples(finite, finite, angle)


def matrix(p) -> np.ndarray:
    return Pose2D(*p).as_matrix()


def assert_same_pose(got, expected, atol=1e-9):
    """Positions within ``atol``, headings within ``atol`` of each other on the circle (a yaw of
    pi and one of -pi are one heading; the matrix's atan2 and a wrapped sum may pick either)."""
    got, expected = np.asarray(got, dtype=float), np.asarray(expected, dtype=float)
    np.testing.assert_allclose(got[:2], expected[:2], atol=atol)
    turn = (got[2] - expected[2] + np.pi) % (2 * np.pi) - np.pi
    assert abs(turn) <= atol, (got, expected)


@given(poses, poses)
def test_compose_and_inverse_match_matrix_products(a, b):
    assert_same_pose(Pose2D.from_matrix(matrix(a) @ matrix(b)).as_array(), compose(a, b))
    assert_same_pose(Pose2D.from_matrix(np.linalg.inv(matrix(a))).as_array(), inverse(a))
    assert_same_pose(Pose2D(*a).compose(Pose2D(*b)).as_array(), compose(a, b))
    assert_same_pose(Pose2D(*a).inverse().as_array(), inverse(a))


@given(poses)
def test_transform_matches_the_matrix(a):
    points = np.array([[1.0, 2.0], [-3.0, 0.5]])
    expected = (matrix(a) @ np.c_[points, np.ones(2)].T).T[:, :2]
    np.testing.assert_allclose(Pose2D(*a).transform(points), expected, atol=1e-9)


@given(st.tuples(finite, finite, angle))
def test_se2_log_inverts_exp(twist):
    np.testing.assert_allclose(se2_log(se2_exp(twist)), twist, atol=1e-7)


def test_exp_of_a_constant_velocity_twist_is_a_circular_arc():
    v, omega = 3.0, 0.8   # 1 s at 3 m/s, turning 0.8 rad/s: the arc of radius v / omega
    radius = v / omega
    np.testing.assert_allclose(se2_exp([v, 0.0, omega]),
                               [radius * math.sin(omega), radius * (1 - math.cos(omega)), omega], atol=1e-12)
    np.testing.assert_allclose(se2_exp([v, 0.0, 1e-9]), [v, v * 1e-9 / 2, 1e-9], rtol=1e-9, atol=1e-15)


def test_interpolation_follows_the_arc_and_extrapolates():
    v, omega, radius = 2.0, 0.5, 4.0
    arc = lambda t: np.array([radius * math.sin(omega * t), radius * (1 - math.cos(omega * t)), omega * t])  # noqa: E731
    key_times = np.array([0, 1_000_000, 2_000_000])
    keys = np.stack([arc(0), arc(1), arc(2)])
    query = np.array([0, 250_000, 1_500_000, 2_000_000, 3_000_000, -500_000])
    expected = np.stack([arc(t / 1e6) for t in query])
    expected[:, 2] = (expected[:, 2] + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(interpolate_poses(query, key_times, keys), expected, atol=1e-9)
    np.testing.assert_allclose(interpolate_poses(query, key_times[:1], keys[:1]), np.tile(keys[0], (6, 1)))
    with pytest.raises(ValueError, match="strictly increasing"):
        interpolate_poses(query, key_times[::-1], keys)


def likelihoods(shape, theta_d=0.7, theta_fa=1e-3, informative=True):
    return Likelihoods(theta_d=np.broadcast_to(theta_d, shape), theta_d_std=np.zeros(shape),
                       theta_fa=np.broadcast_to(theta_fa, shape), theta_fa_std=np.zeros(shape),
                       informative=np.broadcast_to(informative, shape))


def detections(mask, pfa=1e-3):
    mask = np.asarray(mask, dtype=bool)
    zeros = np.zeros(mask.shape)
    return Detections(mask=mask, threshold=zeros, noise_estimate=zeros, n_reference=np.zeros(1, int),
                      tested=np.ones(1, bool), pfa=pfa)


@settings(deadline=None, max_examples=60)
@given(st.tuples(st.floats(-20, 20), st.floats(-20, 20)), angle, st.integers(0, 89), st.integers(5, 299))
def test_a_point_target_at_a_bin_centre_lands_in_its_cell_from_any_pose(target, yaw, a, k):
    """Place the sensor so that the map point ``target`` is the centre of bin (a, k)."""
    cell_m = 0.25
    offset = (np.asarray(target) / cell_m) % 1.0
    assume(np.all(np.minimum(offset, 1.0 - offset) > 1e-3))   # not on a cell boundary
    n_az, n_bins, resolution = 90, 300, 0.1
    azimuths = 2 * np.pi * np.arange(n_az) / n_az
    r = (k + 0.5) * resolution
    heading = yaw + azimuths[a]
    pose = Pose2D(target[0] - r * math.cos(heading), target[1] - r * math.sin(heading), yaw)
    mask = np.zeros((n_az, n_bins), dtype=bool)
    mask[a, k] = True
    scan = make_scan(np.ones((n_az, n_bins)), resolution_m=resolution, azimuths_rad=azimuths, pose=pose)
    grid = GridSpec(resolution_m=cell_m, size_m=(120.0, 120.0))
    m = project_to_grid(scan, detections(mask), likelihoods(mask.shape), grid)
    n_y, n_x = grid.shape
    iy, ix = math.floor((target[1] - grid.origin_m[1]) / cell_m), math.floor((target[0] - grid.origin_m[0]) / cell_m)
    detected = m.cells[m.detected]
    assert iy * n_x + ix in detected.tolist()
    # the other detected cells hold no bin centre: the target's beam crosses them near its range
    oy, ox = np.divmod(detected[detected != iy * n_x + ix], n_x)
    assert np.all(np.hypot(ox - ix, oy - iy) * cell_m <= r * 2 * np.pi / n_az + 2 * cell_m)
    assert np.unique(m.cells).size == m.cells.size


def nearest_bin(point, pose, azimuths, resolution):
    """The (azimuth, bin) whose beam and range interval hold ``point``."""
    dx, dy = point[0] - pose.x_m, point[1] - pose.y_m
    bearing = math.atan2(dy, dx) - pose.yaw_rad
    a = int(np.argmin(np.abs((bearing - azimuths + np.pi) % (2 * np.pi) - np.pi)))
    return a, int(math.hypot(dx, dy) // resolution)


@pytest.mark.slow
@settings(deadline=None, max_examples=25)
@given(st.floats(2.0, 160.0), angle, angle, st.tuples(st.floats(-3, 3), st.floats(-3, 3)))
def test_a_point_target_anywhere_is_detected_in_its_cell_or_next_to_it(r, bearing, yaw, position):
    """Oxford geometry: 0.9 degree beams, 4.32 cm bins, 0.5 m cells. The target's own cell
    detects it, unless that cell holds bin centres but not the target's; then the cell holding
    the target bin's centre does: next to it, or (beyond 64 m, where half the beams' gap is wider
    than a cell) as many cells away as that gap and half a bin reach."""
    n_az, n_bins, resolution, cell_m = 400, 3768, 0.0432, 0.5
    azimuths = -2 * np.pi * (np.arange(n_az) + 0.5) / n_az
    pose = Pose2D(position[0], position[1], yaw)
    target = (pose.x_m + r * math.cos(bearing), pose.y_m + r * math.sin(bearing))
    a, k = nearest_bin(target, pose, azimuths, resolution)
    mask = np.zeros((n_az, n_bins), dtype=bool)
    mask[a, k] = True
    scan = make_scan(np.ones((n_az, n_bins)), resolution_m=resolution, azimuths_rad=azimuths, pose=pose)
    grid = GridSpec(resolution_m=cell_m, size_m=(340.0, 340.0))
    m = project_to_grid(scan, detections(mask), likelihoods(mask.shape), grid)
    n_x = grid.shape[1]

    def cell_of(x, y):
        return math.floor((y - grid.origin_m[1]) / cell_m) * n_x + math.floor((x - grid.origin_m[0]) / cell_m)

    own = cell_of(*target)
    detected = set(m.cells[m.detected].tolist())
    centre_r, centre_h = (k + 0.5) * resolution, yaw + azimuths[a]
    holder = cell_of(pose.x_m + centre_r * math.cos(centre_h), pose.y_m + centre_r * math.sin(centre_h))
    assert own in detected or holder in detected
    if own not in detected:
        assert m.n_bins[m.cells == own].item() >= 1 and holder != own     # the own cell has bins of its own
        oy, ox = divmod(holder, n_x)
        ty, tx = divmod(own, n_x)
        # the target lies within half a gap across and half a bin along of the bin's centre
        reach_m = math.hypot(r * math.pi / n_az, resolution / 2)
        assert 1 <= max(abs(ox - tx), abs(oy - ty)) <= 1 + math.floor(reach_m / cell_m)


def brute_force_cells(scan, mask, theta_d, theta_fa, grid):
    """Per cell, by a loop over bins: the bins whose centre falls inside, and the aggregate."""
    n_y, n_x = grid.shape
    found = {}
    for a in range(scan.n_azimuths):
        pose = scan.poses_per_azimuth()[a]
        for k in range(scan.n_bins):
            r = (k + 0.5) * scan.resolution_m
            h = pose[2] + scan.azimuths_rad[a]
            ix = math.floor((pose[0] + r * math.cos(h) - grid.origin_m[0]) / grid.resolution_m)
            iy = math.floor((pose[1] + r * math.sin(h) - grid.origin_m[1]) / grid.resolution_m)
            if 0 <= ix < n_x and 0 <= iy < n_y:
                found.setdefault(iy * n_x + ix, []).append((a, k))
    out = {}
    for cell, bins in found.items():
        td = np.array([theta_d[b] for b in bins])
        tf = np.array([theta_fa[b] for b in bins])
        star = int(np.argmax(td))
        others = np.prod(np.delete(1 - tf, star))
        out[cell] = (any(mask[b] for b in bins), 1 - (1 - td[star]) * others, 1 - np.prod(1 - tf), len(bins))
    return out


def test_aggregation_matches_a_loop_over_bins():
    rng = np.random.default_rng(1)
    n_az, n_bins = 24, 60
    scan = make_scan(np.ones((n_az, n_bins)), resolution_m=0.1, pose=Pose2D(0.3, -0.2, 0.4))
    mask = rng.random((n_az, n_bins)) < 0.05
    theta_d = rng.uniform(0.2, 0.9, (n_az, n_bins))
    theta_fa = rng.uniform(1e-4, 1e-2, (n_az, n_bins))
    grid = GridSpec(resolution_m=0.5, size_m=(16.0, 16.0))
    lik = Likelihoods(theta_d, np.zeros((n_az, n_bins)), theta_fa, np.zeros((n_az, n_bins)), np.ones(1, bool))
    m = project_to_grid(scan, detections(mask), lik, grid)
    expected = brute_force_cells(scan, mask, theta_d, theta_fa, grid)
    aggregated = m.n_bins > 1
    assert aggregated.sum() > 20
    got = {int(c): i for i, c in enumerate(m.cells)}
    for cell, (det, td, tf, n) in expected.items():
        i = got[cell]
        assert (m.detected[i], m.n_bins[i]) == (det, n)
        assert m.theta_d[i] == pytest.approx(td, rel=1e-12)
        assert m.theta_fa[i] == pytest.approx(tf, rel=1e-9)
    assert np.unique(m.cells).size == m.cells.size


def test_detections_are_never_lost_when_bins_are_finer_than_cells():
    rng = np.random.default_rng(2)
    n_az, n_bins = 360, 2000
    scan = make_scan(np.ones((n_az, n_bins)), resolution_m=0.02, pose=Pose2D(0.1, 0.05, 0.2))
    mask = rng.random((n_az, n_bins)) < 1e-3
    grid = GridSpec(resolution_m=0.5, size_m=(100.0, 100.0))
    m = project_to_grid(scan, detections(mask), likelihoods(mask.shape), grid)
    centres = brute_force_cells(scan, mask, np.full(mask.shape, 0.7), np.full(mask.shape, 1e-3), grid)
    detected = set(m.cells[m.detected].tolist())
    # every cell holding a detected bin's centre detects; cells holding no bin centre may too,
    # from the beams crossing them, but no cell holding only undetected bins does
    assert {c for c, v in centres.items() if v[0]} <= detected
    assert not {c for c, v in centres.items() if not v[0]} & detected
    # near the sensor many bins share a cell, yet each cell is measured once
    assert m.n_bins.max() > 100 and np.unique(m.cells).size == m.cells.size


def test_cells_without_bin_centres_aggregate_the_beams_that_cross_them():
    n_az, n_bins, resolution = 36, 200, 0.2   # 10 degree beams: 7 m apart at 40 m; 0.2 m bins
    origin = (0.013, 0.021)                  # keeps the beams off the cell boundaries
    scan = make_scan(np.ones((n_az, n_bins)), resolution_m=resolution, pose=Pose2D(*origin))
    grid = GridSpec(resolution_m=0.5, size_m=(100.0, 100.0))
    rng = np.random.default_rng(3)
    mask = rng.random((n_az, n_bins)) < 0.02
    theta_d = rng.uniform(0.2, 0.9, mask.shape)
    theta_fa = rng.uniform(1e-4, 1e-2, mask.shape)
    lik = Likelihoods(theta_d, np.zeros(mask.shape), theta_fa, np.zeros(mask.shape), np.ones(1, bool))
    m = project_to_grid(scan, detections(mask), lik, grid)
    x, y = grid.cell_centres()
    xx, yy = np.meshgrid(x - origin[0], y - origin[1])
    radius = np.hypot(xx, yy).ravel()
    observed = np.zeros(grid.n_cells, dtype=bool)
    observed[m.cells] = True
    assert observed[radius < n_bins * resolution - 0.5].all()
    assert not observed[radius > n_bins * resolution + 0.5].any()
    # brute force for cells holding no bin centre: the nearest beam, and its neighbour when the
    # cell reaches past half-way, over the bins of the cell's range extent (centre +- half diagonal)
    centres = brute_force_cells(scan, mask, np.full(mask.shape, 0.7), np.full(mask.shape, 1e-3), grid)
    half = 0.5 * math.sqrt(0.5)
    step = 2 * math.pi / n_az
    checked = 0
    for i in rng.permutation(m.cells.size)[:400]:
        cell = int(m.cells[i])
        if cell in centres:
            continue
        cy = grid.cell_centres()[1][cell // grid.shape[1]] - origin[1]
        cx = grid.cell_centres()[0][cell % grid.shape[1]] - origin[0]
        d, bearing = math.hypot(cx, cy), math.atan2(cy, cx) % (2 * math.pi)
        a = int(round(bearing / step)) % n_az
        offset = (bearing - a * step + math.pi) % (2 * math.pi) - math.pi
        beams = [a] + ([(a + (1 if offset >= 0 else -1)) % n_az] if abs(offset) + math.asin(min(half / d, 1)) > step / 2 else [])
        k0, k1 = int(max(d - half, 0) // resolution), min(int((d + half) // resolution), n_bins - 1)
        expected = [(b, k) for b in beams for k in range(k0, k1 + 1)]
        assert m.n_bins[i] == len(expected)
        assert m.detected[i] == any(mask[b, k] for b, k in expected)
        keep = np.array([1 - theta_fa[b, k] for b, k in expected])
        strongest = int(np.argmax([theta_d[b, k] for b, k in expected]))
        td = theta_d[expected[strongest]]
        assert m.theta_fa[i] == pytest.approx(1 - keep.prod(), rel=1e-9)
        assert m.theta_d[i] == pytest.approx(1 - (1 - td) * np.delete(keep, strongest).prod(), rel=1e-9)
        checked += 1
    assert checked > 100


def test_a_sector_scan_claims_no_cell_outside_its_sector():
    azimuths = np.deg2rad(np.arange(0.0, 90.0, 5.0))
    scan = make_scan(np.ones((azimuths.size, 30)), resolution_m=1.0, azimuths_rad=azimuths)
    grid = GridSpec(resolution_m=0.5, size_m=(80.0, 80.0))
    m = project_to_grid(scan, detections(np.zeros((azimuths.size, 30))), likelihoods((azimuths.size, 30)), grid)
    x, y = grid.cell_centres()
    xx, yy = np.meshgrid(x, y)
    bearing = np.degrees(np.arctan2(yy, xx)).ravel()[m.cells]
    assert bearing.min() > -2.5 - 1.0 and bearing.max() < 87.5 + 2.5 + 1.0


def test_uninformative_bins_are_left_out():
    scan = make_scan(np.ones((8, 20)), resolution_m=1.0)
    informative = np.ones(20, bool)
    informative[:5] = False
    m = project_to_grid(scan, detections(np.ones((8, 20))), likelihoods((8, 20), informative=informative),
                        GridSpec(resolution_m=1.0, size_m=(60.0, 60.0)))
    x, y = GridSpec(resolution_m=1.0, size_m=(60.0, 60.0)).cell_centres()
    radius = np.hypot(*np.meshgrid(x, y)).ravel()[m.cells]
    assert radius.min() > 4.0


def test_each_azimuth_uses_its_own_pose():
    n_az, n_bins = 4, 10
    azimuths = np.zeros(n_az)            # all beams along the sensor's x axis
    per_azimuth = np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 4.0, 0.0], [0.0, 6.0, 0.0]])
    mask = np.zeros((n_az, n_bins), bool)
    mask[:, 4] = True                    # a target 4.5 m ahead of every azimuth's own position
    scan = make_scan(np.ones((n_az, n_bins)), resolution_m=1.0, azimuths_rad=azimuths, azimuth_poses=per_azimuth)
    grid = GridSpec(resolution_m=1.0, size_m=(20.0, 20.0), origin_m=(-10.0, -10.0))
    m = project_to_grid(scan, detections(mask), likelihoods(mask.shape), grid)
    n_x = grid.shape[1]
    assert sorted(m.cells[m.detected].tolist()) == [(10 + y) * n_x + 14 for y in (0, 2, 4, 6)]


def test_azimuth_lookup_agrees_with_a_brute_force_search():
    rng = np.random.default_rng(4)
    bearings = rng.uniform(-10, 10, 500)
    for azimuths in (-2 * np.pi * (np.arange(400) + 0.5) / 400, np.sort(rng.uniform(0, 2 * np.pi, 50))):
        index, within = AzimuthLookup(azimuths)(bearings)
        distance = np.abs((bearings[:, None] - azimuths[None, :] + np.pi) % (2 * np.pi) - np.pi)
        np.testing.assert_allclose(distance[np.arange(500), index], distance.min(axis=1), atol=1e-12)
        # within: no farther than half the gap from the nearest azimuth to its nearer neighbour
        gaps = np.abs((azimuths[:, None] - azimuths[None, :] + np.pi) % (2 * np.pi) - np.pi)
        np.fill_diagonal(gaps, np.inf)
        half = gaps.min(axis=1)[index] / 2
        np.testing.assert_array_equal(within, distance.min(axis=1) <= half * (1 + 1e-9))


PASS_CASES = ["non-uniform", "uniform", "partly informative", "window cut by bounds", "irregular azimuths",
              "sector", "false alarms by context", "an inverse sensor model", "beams through cell centres"]


def pass_inputs(case):
    """A moving scan, its likelihoods and a window, for comparing a compiled pass with numpy."""
    from radarmap.grid import BlockStore
    from radarmap.projection import _BinValues, _Window

    rng = np.random.default_rng(4)
    n_az, n_bins = 90, 400
    motion = np.cumsum(np.full((n_az, 3), [0.02, 0.01, 0.002]), axis=0) + [1.3, -0.7, 0.2]
    if case == "beams through cell centres":
        # still, at the origin, a beam every 5 degrees: the cells on the diagonals lie on beams,
        # where the side of the neighbour is decided by libm's bearing
        n_az, motion = 72, np.zeros((72, 3))
    azimuths = None
    if case == "irregular azimuths":
        azimuths = np.sort(rng.uniform(0, 2 * np.pi, n_az))
    elif case == "sector":
        azimuths = np.deg2rad(np.linspace(-40.0, 50.0, n_az))
    scan = make_scan(np.ones((n_az, n_bins)), resolution_m=0.05, azimuth_poses=motion,
                     **({} if azimuths is None else {"azimuths_rad": azimuths}))
    mask = rng.random((n_az, n_bins)) < 0.05
    # 8-bit-like likelihoods: many equal theta_d, so the strongest bin's ties matter
    theta_d = np.round(rng.uniform(0.2, 0.9, (n_az, n_bins)), 2)
    shape = (n_az, n_bins)
    if case == "uniform":
        lik = Likelihoods(np.array(0.7), np.array(0.0), np.array(1e-3), np.array(0.0), np.ones(1, bool))
    elif case == "an inverse sensor model":
        # per-cell likelihoods: the strongest bin's values are the cell's
        lik = Likelihoods(theta_d, rng.uniform(0, 0.1, shape), rng.uniform(1e-4, 1e-2, shape), np.full(shape, 1e-4),
                          rng.random(shape) < 0.9, per_cell=True)
    elif case == "false alarms by context":
        # three rates in runs along range (near, clear, shadow behind a random bin) and a few
        # lone bins on another
        rates, spreads = np.array([3e-3, 1e-6, 4e-5]), np.array([1e-3, 5e-7, 2e-5])
        context = np.where(np.arange(n_bins) < 40, 0, 1) * np.ones((n_az, 1), dtype=int)
        context[np.arange(n_bins) > rng.integers(100, n_bins, n_az)[:, None]] = 2
        context[rng.random(shape) < 0.01] = 0
        lik = Likelihoods(theta_d, rng.uniform(0, 0.1, shape), rates[context], spreads[context],
                          rng.random(shape) < 0.9)
    else:
        informative = rng.random(shape) < 0.8 if case == "partly informative" else np.ones(1, bool)
        lik = Likelihoods(theta_d, rng.uniform(0, 0.1, shape), rng.uniform(1e-4, 1e-2, shape),
                          np.full(shape, 1e-4), informative)
    bounds = {"size_m": (9.0, 6.0), "origin_m": (-2.0, -3.0)} if case == "window cut by bounds" else {}
    store = BlockStore(GridSpec(resolution_m=0.25, **bounds))
    poses = scan.poses_per_azimuth()
    return scan, poses, _BinValues(shape, detections(mask), lik), _Window.of(scan, poses, store)


def assert_same_measurements(got, expected):
    for field in ("cells", "detected", "theta_d", "theta_d_std", "theta_fa", "theta_fa_std", "n_bins"):
        np.testing.assert_array_equal(getattr(got, field), getattr(expected, field), err_msg=field)


@pytest.mark.parametrize("case", PASS_CASES)
def test_the_compiled_bin_centre_pass_equals_whole_array_numpy(case):
    from reference.projection import cells_of_bin_centres_reference

    from radarmap.projection import _cells_of_bin_centres

    scan, poses, bins, window = pass_inputs(case)
    got = _cells_of_bin_centres(scan, poses, bins, window)
    expected = cells_of_bin_centres_reference(scan, poses, bins, window)
    np.testing.assert_array_equal(got[1], expected[1])
    assert got[2:] == expected[2:]
    assert_same_measurements(got[0], expected[0])


@pytest.mark.parametrize("n_parts", [1, 2, 3, 7])
def test_bin_centre_sums_split_between_threads_equal_a_loop_over_the_bins(n_parts):
    from radarmap.projection_kernels import sums_per_cell

    rng = np.random.default_rng(n_parts)
    n_az, n_bins, n_cells = 40, 60, 50
    cell = rng.integers(-1, 40, size=(n_az, n_bins)).astype(np.int32)
    cell[:, 10:20] = rng.integers(0, 5, size=(n_az, 1))          # runs of one cell within rows
    mask = rng.random((n_az, n_bins)) < 0.05
    # ties, to be broken to the last bin; -inf (chosen over the initial -inf) and NaN (never chosen)
    theta_d = rng.choice([0.2, 0.5, 0.9, -np.inf, np.nan], p=[0.3, 0.3, 0.3, 0.05, 0.05], size=(n_az, n_bins))
    theta_d[:, 30:40] = rng.choice([-np.inf, np.nan], size=(n_az, 10))
    cell[:, 30:40] = rng.integers(45, 48, size=(n_az, 1))         # cells with no ordinary score
    cell[:, 40:43] = -1
    cell[0, 40:43], theta_d[0, 40:43] = 49, -np.inf                 # in the first row only, -inf only
    cells = np.unique(cell[cell >= 0])
    codes, zero = np.zeros((n_az, n_bins), dtype=np.uint8), np.zeros(1)
    detected, _, _, strongest = sums_per_cell(cell, cells, n_cells, mask, codes, zero, zero, theta_d,
                                              sum_values=False, strongest_score=True, n_parts=n_parts)
    for i, c in enumerate(cells):
        members = np.flatnonzero(cell.ravel() == c)
        assert detected[i] == mask.ravel()[members].any()
        scores = theta_d.ravel()[members]
        chosen = np.flatnonzero(scores == np.nanmax(scores)) if np.any(~np.isnan(scores)) else []
        assert strongest[i] == (members[chosen[-1]] if len(chosen) else 0)


# each case compiles the pass for other array layouts (a minute of CI's time in all): five of
# them in the README's test command, the others with the heavy tests
QUICK_PASS_CASES = ("non-uniform", "sector", "false alarms by context", "an inverse sensor model",
                    "beams through cell centres")


@pytest.mark.parametrize("case", [c if c in QUICK_PASS_CASES else pytest.param(c, marks=pytest.mark.heavy)
                                  for c in PASS_CASES])
def test_the_compiled_crossed_cell_pass_equals_whole_array_numpy(case):
    from reference.projection import cells_crossed_by_beams_reference

    from radarmap.projection import _cells_crossed_by_beams, _cells_of_bin_centres

    scan, poses, bins, window = pass_inputs(case)
    counts = _cells_of_bin_centres(scan, poses, bins, window)[1]
    got = _cells_crossed_by_beams(scan, poses, counts, bins, window)
    expected = cells_crossed_by_beams_reference(scan, poses, counts, bins, window)
    assert got.cells.size > {"window cut by bounds": 5, "sector": 300}.get(case, 1000)
    assert_same_measurements(got, expected)


def test_the_near_bearing_is_within_its_bound_everywhere():
    from radarmap.crossing_kernels import ATAN2_NEAR_RAD, _atan2_near

    rng = np.random.default_rng(11)
    angle = np.concatenate([rng.uniform(-np.pi, np.pi, 200_000), np.arange(-8, 9) * np.pi / 8])
    radius = np.concatenate([10.0 ** rng.uniform(-3, 3, 200_000), np.ones(17)])
    y = np.concatenate([radius * np.sin(angle), [0.0, -0.0, 0.0, -0.0, 1.0, -1.0, 1e-300, 5e-324]])
    x = np.concatenate([radius * np.cos(angle), [1.0, 1.0, -1.0, -1.0, 0.0, 0.0, -1.0, 1.0]])
    near = np.array([_atan2_near(a, b) for a, b in zip(y, x)])
    error = np.abs(near - np.arctan2(y, x))
    error = np.minimum(error, 2 * np.pi - error)                  # -pi and pi are one bearing
    assert error.max() <= ATAN2_NEAR_RAD, error.max()
    assert error.max() > ATAN2_NEAR_RAD / 10                      # the bound is the fit's, not loose
    assert np.isnan(_atan2_near(0.0, 0.0)) and np.isnan(_atan2_near(-0.0, -0.0))
    assert np.isnan(_atan2_near(np.nan, 1.0)) and np.isnan(_atan2_near(1.0, np.nan))


def test_the_crossed_cell_pass_at_a_yaw_of_2_to_the_34_equals_numpy():
    """A yaw so large that subtracting it rounds to 2e-6 rad: the near bearings must not be
    used (their margin would not hold), and the exact path gives numpy's cells."""
    from reference.projection import cells_crossed_by_beams_reference

    from radarmap.grid import BlockStore
    from radarmap.projection import _BinValues, _cells_crossed_by_beams, _cells_of_bin_centres, _Window

    rng = np.random.default_rng(0)
    shape = (3600, 80)
    lik = Likelihoods(np.round(rng.uniform(0.2, 0.9, shape), 2), np.array(0.0), np.array(1e-3), np.array(0.0),
                      np.ones(1, bool))
    mask = rng.random(shape) < 0.1
    bins = _BinValues(shape, detections(mask), lik)
    # with the near bearings these three yaws gave a cell another strongest bin or decision
    for yaw in (2.0 ** 34 + 0.37, 2.0 ** 34 + 7 * 0.37, 2.0 ** 34 + 12 * 0.37):
        scan = make_scan(np.ones(shape), resolution_m=0.5, pose=Pose2D(0.1, 0.2, yaw))
        poses = scan.poses_per_azimuth()
        window = _Window.of(scan, poses, BlockStore(GridSpec(resolution_m=0.25)))
        counts = _cells_of_bin_centres(scan, poses, bins, window)[1]
        got = _cells_crossed_by_beams(scan, poses, counts, bins, window)
        assert got.cells.size > 1000
        assert_same_measurements(got, cells_crossed_by_beams_reference(scan, poses, counts, bins, window))


def test_decisions_from_a_near_bearing_are_the_exact_ones_or_none():
    """Every decision taken from a bearing off by up to ATAN2_NEAR_RAD is the one taken from
    the exact bearing, or is left to it (-1), on bearings crowded at the boundaries."""
    from radarmap.crossing_kernels import (ATAN2_NEAR_RAD, _nearest_azimuth, _reaches, _sure_reaches,
                                           _sure_uniform_row)
    from radarmap.geometry import AzimuthLookup

    rng = np.random.default_rng(12)
    n = 400
    lookup = AzimuthLookup(2 * np.pi * np.arange(n) / n + 0.003)
    step = 2 * np.pi / n
    # bearings at, and within a few margins of, the half-way lines and 0 / 2 pi
    boundaries = np.concatenate([(np.arange(n) + 0.5) * step + 0.003, [0.0, 2 * np.pi, -2 * np.pi]])
    exact = np.concatenate([rng.uniform(-7.0, 7.0, 20_000),
                            rng.choice(boundaries, 20_000) + rng.uniform(-3e-6, 3e-6, 20_000)])
    near = exact + rng.uniform(-ATAN2_NEAR_RAD, ATAN2_NEAR_RAD, exact.size)
    decided = 0
    for b, b_near in zip(exact, near):
        row = _sure_uniform_row(b_near, lookup.sorted[0], 1.0 / lookup.step, n)
        if row >= 0:
            decided += 1
            assert lookup.order[row] == _nearest_azimuth(b, lookup.sorted, lookup.order, lookup.half_width,
                                                         lookup.step, lookup.uniform)[0], b
    assert exact.size // 2 < decided < exact.size                   # both ways taken
    # reaching the neighbour: offsets around half a gap less the cell's angular half-width
    distance = rng.uniform(5.0, 150.0, 40_000)
    half_diagonal, half_gap = 0.35, 0.5 * step
    offset = half_gap - np.arcsin(half_diagonal / distance) + rng.uniform(-4e-6, 4e-6, distance.size)
    offset[::2] = rng.uniform(-half_gap, half_gap, distance.size // 2)
    offset_near = offset + rng.uniform(-ATAN2_NEAR_RAD, ATAN2_NEAR_RAD, offset.size)
    decided = 0
    for o, o_near, d in zip(offset, offset_near, distance):
        sure = _sure_reaches(o_near, half_diagonal, d, half_gap)
        if sure >= 0:
            decided += 1
            assert bool(sure) == _reaches(o, half_diagonal, d, half_gap, d, 0.0), (o, d)
    assert 0.5 * offset.size < decided < offset.size


def test_bin_spans_by_square_root_are_those_by_hypot():
    from radarmap.crossing_kernels import _bin_span

    rng = np.random.default_rng(13)
    bin_m, half_diagonal = 0.0432, 0.25 * np.sqrt(0.5)
    # distances whose (d -/+ h) / bin are integers to within a few units in the last place
    k = rng.integers(1, 3768, 20_000)
    distance = np.where(rng.random(k.size) < 0.5, k * bin_m + half_diagonal, k * bin_m - half_diagonal)
    distance = distance * (1.0 + rng.integers(-4, 5, k.size) * 2.0 ** -52)
    angle = rng.uniform(-np.pi, np.pi, k.size)
    cases = [(d, a, bin_m) for d, a in zip(np.concatenate([distance, rng.uniform(0.0, 170.0, 5000)]),
                                           np.concatenate([angle, rng.uniform(-np.pi, np.pi, 5000)]))]
    # and quotients of millions of bins (tiny bins), where a fixed margin would not hold
    tiny = 1.2336765239467071e-06
    k = rng.integers(2 ** 20, 2 ** 25, 5000)
    cases += [(kk * tiny + half_diagonal, a, tiny) for kk, a in zip(k, rng.uniform(-np.pi, np.pi, k.size))]
    for d, a, bin_m in cases:
        dx, dy = d * np.cos(a), d * np.sin(a)
        first, last, _ = _bin_span(dx, dy, half_diagonal, bin_m, 1.0 / bin_m)
        d_exact = float(np.hypot(dx, dy))           # libm's, as numba's and the numpy reference's (not CPython's own)
        assert (first, last) == (math.floor(max(d_exact - half_diagonal, 0.0) / bin_m),
                                 math.floor((d_exact + half_diagonal) / bin_m))


FA_TERM_CASES = ["contexts", "constant rate, per-bin spread", "per-bin rate, constant spread", "a row broadcast",
                 "too many to memo", "signed zeros and NaN"]


@pytest.mark.parametrize("case", FA_TERM_CASES)
def test_false_alarm_terms_once_per_distinct_pair_equal_numpy_per_bin(case):
    from radarmap.projection import FA_MAX, _decoded, _false_alarm_codes, _squeeze

    rng = np.random.default_rng(FA_TERM_CASES.index(case))
    shape = (60, 500)
    rates = rng.uniform(1e-9, 0.5, 7)
    codes = rng.integers(0, 7, shape)
    theta_fa, theta_fa_std = {
        "contexts": (rates[codes], rates[codes] * 0.5),
        "constant rate, per-bin spread": (np.array(1e-6), rates[codes]),
        "per-bin rate, constant spread": (rates[codes], np.array(0.01)),
        "a row broadcast": (np.broadcast_to(rates[codes[0]], shape), np.array(0.0)),
        "too many to memo": (rng.uniform(0.0, 1.0, shape), rng.uniform(0.0, 1.0, shape)),
        "signed zeros and NaN": (np.array([0.0, -0.0, np.nan, 1.0, 0.3])[codes % 5], np.array(1e-3)),
    }[case]
    theta_fa, theta_fa_std = _squeeze(theta_fa, shape), _squeeze(theta_fa_std, shape)
    codes, log_keep_table, sensitivity_table, std_table = _false_alarm_codes(theta_fa, theta_fa_std)
    one_rate, one_std = np.ndim(theta_fa) == 0, np.ndim(theta_fa_std) == 0
    log_keep = _decoded(codes, log_keep_table, one_rate, shape)
    sensitivity = _decoded(codes, sensitivity_table, one_rate and one_std, shape)
    if not one_std:                     # the spread of every bin read back through its code
        np.testing.assert_array_equal(_decoded(codes, std_table, False, shape).view(np.uint64),
                                      np.asarray(theta_fa_std).view(np.uint64))
    expected_log_keep = np.log1p(-np.minimum(theta_fa, FA_MAX))
    expected_sensitivity = theta_fa_std / np.exp(expected_log_keep)
    assert np.shape(log_keep) == np.shape(expected_log_keep)
    assert np.shape(sensitivity) == np.shape(expected_sensitivity)
    np.testing.assert_array_equal(np.asarray(log_keep).view(np.uint64), expected_log_keep.view(np.uint64))
    np.testing.assert_array_equal(np.asarray(sensitivity).view(np.uint64), expected_sensitivity.view(np.uint64))


def test_distinct_pairs_numbers_pairs_in_order_of_first_appearance_and_gives_up_past_its_limit():
    from radarmap.projection_kernels import distinct_pairs

    first = np.array([[0.5, 0.5, 0.25, 0.5], [0.25, -0.0, 0.0, 0.5]])
    second = np.array([[1.0, 2.0, 1.0, 1.0], [1.0, 1.0, 1.0, 2.0]])
    codes, first_at = distinct_pairs(first, second)
    np.testing.assert_array_equal(codes, [[0, 1, 2, 0], [2, 3, 4, 1]])
    np.testing.assert_array_equal(first_at, [0, 1, 2, 5, 6])
    assert distinct_pairs(first, second, limit=4) is None
    assert distinct_pairs(first, second, limit=5) is not None


def test_cell_likelihoods_are_the_whole_array_expressions_bit_for_bit():
    """The compiled cell likelihoods against numpy's expressions they replaced (the strongest
    bin's values as arrays and as scalars; sums from 0 to far below exp's range): the same
    operations with libm's exponentials bit for bit, and within a few units in the last place
    of numpy's own (where numpy uses its vector exponentials, AVX-512, their last bits differ)."""
    from reference import libm

    from radarmap.projection_kernels import cell_likelihoods

    rng = np.random.default_rng(41)
    n = 200_000
    log_q = -np.concatenate([rng.exponential(1e-6, n // 4), rng.exponential(0.05, n // 4), rng.exponential(5.0, n // 4),
                             rng.uniform(0.0, 800.0, n // 4 - 3), [0.0, -0.0, np.inf]])
    log_keep = np.maximum(log_q, -rng.exponential(1e-3, n))
    sensitivity = rng.exponential(1e-3, n)
    theta_d, theta_d_std = rng.random(n), rng.exponential(0.1, n)
    for strongest in ((theta_d, theta_d_std, log_keep), (0.4, 0.05, -1e-6)):
        d, d_std, keep = strongest
        got = cell_likelihoods(log_q, sensitivity, d, d_std, keep)
        for exp, expm1, bitwise in ((libm.exp, libm.expm1, True), (np.exp, np.expm1, False)):
            others_keep = exp(log_q - keep)
            expected = (1.0 - (1.0 - d) * others_keep, d_std * others_keep, -expm1(log_q), exp(log_q) * sensitivity)
            for value, want in zip(got, expected):
                want = np.broadcast_to(want, (n,))
                if bitwise:
                    np.testing.assert_array_equal(value.view(np.uint64), want.view(np.uint64))
                else:
                    np.testing.assert_allclose(value, want, rtol=1e-14, atol=4.5e-16)  # 2 ulp of 1
