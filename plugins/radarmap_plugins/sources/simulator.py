"""The ``simulator`` source: noisy power-range spectra from a scene with known ground truth."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

import radarmap
from radarmap import (
    BuildContext,
    GridSpec,
    GroundTruth,
    ParameterError,
    Pose2D,
    Scan,
    ScanSource,
    SourceParams,
    check_range,
)
from radarmap.formats.oxford import counts_to_power, power_to_counts
from radarmap.geometry import compose, inverse

from . import radar_model
from .scenes import SCENES, Scene, rasterize

SCENE_DEFAULT = "scene"
#: The most scans a drive once round a scene may take (at 4 Hz, about 29 days).
MAX_DRIVE_SCANS = 1e7
SceneDefault = Literal["scene"]


class SimulatorSource(ScanSource):
    """Simulate a scanning FMCW radar moving through a scene (the paper's sensor model block).

    Exponential noise, Swerling I targets, range spread, an optional multipath ghost,
    occlusion and partial penetration of foliage (see ``radar_model``). Parameters set to
    ``scene`` take the scene's own value (shown filled in, in the run's effective config).
    Scans are reproducible from the run's seed; iterating twice gives the same scans.
    """

    name: ClassVar[str] = "simulator"

    @dataclass(frozen=True, kw_only=True)
    class Params(SourceParams):
        """
        Attributes
        ----------
        scene : "carpark", "single_bearing" or "town"
        n_scans : int
            Scans the simulation has (carpark and town: one loop of the drive).
        n_azimuths, n_bins : int
            Scan shape.
        resolution_m : float
            Range bin size.
        noise_power_db : float
            Mean noise power, dB (linear power 10^(x/10)).
        speed_mps : float
            Vehicle speed along the scene's path (carpark 5, town 10).
        scan_rate_hz : float
            Revolutions per second; azimuths are spread over one revolution.
        beamwidth_deg : float
            3 dB beam width; ``beam_rays`` sub-rays sample it.
        beam_rays : int
        range_spread_bins : float
            Width of a return's range point-spread (0: none).
        multipath_loss_db : float or None
            Ghost of each azimuth's strongest wall or car return at twice its range, this much
            weaker; None: no ghosts.
        leakage_snr_db : float or None
            Near-range leakage SNR at 0 m; None: none.
        clutter : "gaussian" or "weibull"
            Noise: complex Gaussian (exponential power), or Weibull-distributed power of shape
            ``clutter_shape`` drawn by the ``weibull`` noise model and added to the targets'
            power (spiky sea or ground clutter for shapes below 1).
        clutter_shape : float
        output : "power" or "envelope"
            What the scans hold: linear power, or its square root (for envelope noise models).
        quantize_db_per_count : float or None
            Round power to 8-bit counts of this many dB, as a Navtech sensor does.
        start_time_us : int
            UNIX time of the first scan.
        """

        scene: Literal["carpark", "single_bearing", "town"] = "carpark"
        n_scans: int | SceneDefault = SCENE_DEFAULT
        n_azimuths: int | SceneDefault = SCENE_DEFAULT
        n_bins: int | SceneDefault = SCENE_DEFAULT
        resolution_m: float | SceneDefault = SCENE_DEFAULT
        noise_power_db: float = 10.0
        speed_mps: float | SceneDefault = SCENE_DEFAULT
        scan_rate_hz: float = 4.0
        beamwidth_deg: float = 1.8
        beam_rays: int = 5
        range_spread_bins: float = 1.0
        multipath_loss_db: float | None | SceneDefault = SCENE_DEFAULT
        leakage_snr_db: float | None | SceneDefault = SCENE_DEFAULT
        clutter: Literal["gaussian", "weibull"] = "gaussian"
        clutter_shape: float = 1.0
        output: Literal["power", "envelope"] = "power"
        quantize_db_per_count: float | None = None
        start_time_us: int = 1_600_000_000_000_000

        def __post_init__(self) -> None:
            super().__post_init__()
            scene = SCENES[self.scene]()
            defaults = {"multipath_loss_db": 10.0, "speed_mps": 5.0, **scene.defaults}
            for name, value in defaults.items():
                if getattr(self, name) == SCENE_DEFAULT:
                    object.__setattr__(self, name, value)
            check_range("speed_mps", self.speed_mps, low=0.0)
            # a scan every 17 minutes at the slowest (a drive's stamps stay far inside int64)
            check_range("scan_rate_hz", self.scan_rate_hz, low=1e-3, high=1e6)
            if self.n_scans == SCENE_DEFAULT:
                # a scene without a scan count of its own is driven once round, at the speed set
                if scene.path is None or self.speed_mps == 0:
                    raise ParameterError("n_scans", f"scene {self.scene!r} needs a number of scans here")
                scans = scene.path.length_m * self.scan_rate_hz / self.speed_mps
                if not scans <= MAX_DRIVE_SCANS:
                    raise ParameterError("speed_mps", f"drives scene {self.scene!r} once round in {scans:.3g} scans at "
                                                      f"{self.speed_mps:g} m/s; at most {MAX_DRIVE_SCANS:g} (a faster "
                                                      "speed, or n_scans)")
                object.__setattr__(self, "n_scans", math.ceil(scans))
            check_range("n_scans", self.n_scans, low=1)
            check_range("n_azimuths", self.n_azimuths, low=1, high=100_000)
            check_range("n_bins", self.n_bins, low=1, high=100_000)
            check_range("resolution_m", self.resolution_m, low=0.0, low_open=True)
            check_range("noise_power_db", self.noise_power_db, low=-300.0, high=300.0)     # powers stay finite
            check_range("beamwidth_deg", self.beamwidth_deg, low=0.0, high=90.0, low_open=True)
            check_range("beam_rays", self.beam_rays, low=1, high=64)
            check_range("range_spread_bins", self.range_spread_bins, low=0.0, high=50.0)
            check_range("clutter_shape", self.clutter_shape, low=0.1, high=20.0)
            if self.quantize_db_per_count is not None:
                check_range("quantize_db_per_count", self.quantize_db_per_count, low=0.0, high=10.0, low_open=True)
            if 1e6 / (self.scan_rate_hz * self.n_azimuths) < 1.0:
                # the stamps are whole microseconds: azimuths (and scans) at one time otherwise
                raise ParameterError("scan_rate_hz", f"at most {1e6 / self.n_azimuths:g} Hz for {self.n_azimuths} "
                                                     f"azimuths (a microsecond an azimuth, the stamps' resolution), "
                                                     f"got {self.scan_rate_hz:g}")
            for name in ("multipath_loss_db", "leakage_snr_db"):
                if getattr(self, name) is not None:
                    check_range(name, getattr(self, name), low=-300.0, high=300.0)     # powers stay finite
            if self.n_azimuths * self.n_bins > 50_000_000:
                raise ParameterError("n_bins", f"{self.n_azimuths} x {self.n_bins} bins per scan is too large")

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        super().__init__(params, context=context)
        self.scene: Scene = SCENES[params.scene]()
        self._seed = int(context.rng.integers(2**63))
        p = params
        n = p.n_azimuths
        # A Navtech radar turns clockwise seen from above: azimuths decrease with time.
        self.azimuths_rad = np.zeros(1) if n == 1 else -2.0 * np.pi * (np.arange(n) + 0.5) / n
        # map frame = the sensor frame at the first scan's first azimuth
        self.T_map_world = inverse(self._world_poses(np.array([self.azimuth_times_s(0)[0]]))[0])
        self._objects = self.scene.arrays()
        self._clutter = None
        if params.clutter == "weibull":
            clutter = {"type": "weibull", "shape": params.clutter_shape}
            if context.create is not None:
                self._clutter = context.create("noise_model", clutter)
            else:
                self._clutter = radarmap.create("noise_model", clutter, context=context)

    def _available_scans(self) -> int:
        return self.params.n_scans

    def describe(self) -> str:
        p = self.params
        return (f"simulator: scene {p.scene}, {self.expected_scans} scans of {p.n_azimuths} azimuths x "
                f"{p.n_bins} bins at {p.resolution_m} m")

    def azimuth_times_s(self, scan_index: int) -> np.ndarray:
        """Time of every azimuth of a scan since the start, seconds, shape (n_azimuths,)."""
        period = 1.0 / self.params.scan_rate_hz
        return (scan_index + np.arange(self.params.n_azimuths) / self.params.n_azimuths) * period

    def _world_poses(self, times_s: np.ndarray) -> np.ndarray:
        return self.scene.sensor_poses(times_s, self.params.speed_mps)

    def map_poses(self, times_s: np.ndarray) -> np.ndarray:
        """Sensor poses in the map frame at ``times_s``, shape (n, 3)."""
        return compose(self.T_map_world, self._world_poses(times_s))

    def mean_snr(self, world_poses: np.ndarray) -> np.ndarray:
        """Mean SNR of every bin (before range spread) seen from one pose per azimuth.

        Each azimuth's sub-rays are traced against only the objects they can meet within range
        (:func:`radar_model.objects_in_view`): what lies farther returns in no bin, so the
        result is the one that tracing every ray against every object gives.

        Parameters
        ----------
        world_poses : ndarray, shape (n_azimuths, 3)

        Returns
        -------
        ndarray, shape (n_azimuths, n_bins)
        """
        p = self.params
        offsets, weights = radar_model.beam_offsets(math.radians(p.beamwidth_deg), p.beam_rays)
        n_az, n_sub = p.n_azimuths, offsets.size
        heading = (world_poses[:, 2] + self.azimuths_rad)[:, None] + offsets
        origins = np.repeat(world_poses[:, :2], n_sub, axis=0)
        directions = np.column_stack([np.cos(heading).ravel(), np.sin(heading).ravel()])
        # one bin of slack; a return beyond the last bin is dropped before the range spread
        max_range = (p.n_bins + 1) * p.resolution_m
        # the objects within range of the scan, then those in each azimuth's beam
        in_range = radar_model.objects_in_view(self._objects, origins, heading.reshape(1, -1), max_range)[0]
        scene = self._objects.take(np.flatnonzero(in_range))
        n_rays = n_az * n_sub
        snr, ghost_range, ghost_snr = np.zeros((n_rays, p.n_bins)), np.zeros(n_rays), np.zeros(n_rays)
        if len(scene):
            seen = radar_model.objects_in_view(scene, origins, heading, max_range)
            candidates = np.repeat(radar_model.candidate_lists(seen), n_sub, axis=0)
            t_in, t_out = radar_model.ray_intervals(origins, directions, scene, candidates)
            snr, ghost_range, ghost_snr = radar_model.ray_snr_profiles(t_in, t_out, scene, p.n_bins, p.resolution_m,
                                                                       candidates)
        if p.multipath_loss_db is not None:
            # each sub-ray's strongest wall or car return comes back again from twice its range
            snr = radar_model.add_multipath(snr, ghost_range, ghost_snr, p.multipath_loss_db, p.resolution_m)
        snr = np.einsum("asb,s->ab", snr.reshape(n_az, n_sub, p.n_bins), weights)
        if p.leakage_snr_db is not None:
            snr = snr + radar_model.leakage_snr((np.arange(p.n_bins) + 0.5) * p.resolution_m, p.leakage_snr_db)
        return snr

    def _scans(self) -> Iterator[Scan]:
        p = self.params
        rng = np.random.default_rng(self._seed)
        noise_power = 10.0 ** (p.noise_power_db / 10.0)
        moving = self.scene.path is not None and p.speed_mps > 0
        for index in range(p.n_scans):
            times_s = self.azimuth_times_s(index)
            world = self._world_poses(times_s)
            snr = self.mean_snr(world)
            if self._clutter is None:
                power = radar_model.draw_power(snr, noise_power, p.range_spread_bins, rng)
            else:
                # Weibull power of mean noise_power: scale b = mean / Gamma(1 + 1/c)
                scale = noise_power / math.gamma(1.0 + 1.0 / p.clutter_shape)
                power = (self._clutter.sample(snr.shape, rng, scale=scale)
                         + noise_power * radar_model.draw_target_power(snr, p.range_spread_bins, rng))
            if p.quantize_db_per_count is not None:
                power = counts_to_power(power_to_counts(power, p.quantize_db_per_count), p.quantize_db_per_count)
            if p.output == "envelope":
                power = np.sqrt(power)
            poses = compose(self.T_map_world, world)
            stamps = p.start_time_us + np.rint(times_s * 1e6).astype(np.int64)
            yield Scan(
                power=power,
                azimuths_rad=self.azimuths_rad,
                resolution_m=p.resolution_m,
                timestamp_us=int(stamps[0]),
                pose=Pose2D(*poses[0]),
                azimuth_timestamps_us=stamps,
                azimuth_poses=poses if moving else None,
                index=index,
                label=f"simulated {p.scene} scan {index}",
            )

    def truth_grid(self, resolution_m: float, margin_m: float = 5.0) -> GridSpec:
        """A grid in the map frame covering every object of the scene, with a margin."""
        objects = self.scene.arrays(self.T_map_world)
        reach = np.where(objects.is_box, np.hypot(*objects.half_size_m.T), objects.radius_m)
        lo = (objects.centre_m - reach[:, None]).min(axis=0) - margin_m
        hi = (objects.centre_m + reach[:, None]).max(axis=0) + margin_m
        return GridSpec(resolution_m=resolution_m, size_m=tuple(hi - lo), origin_m=tuple(lo))

    def ground_truth(self, grid: GridSpec) -> GroundTruth:
        occupied, scorable = rasterize(self.scene.arrays(self.T_map_world), grid)
        return GroundTruth(grid, occupied, scorable)
