"""``odometry: cfear``: poses from the radar itself (method.md 10, after Adolfsson et al., "CFEAR
Radarodometry", IROS 2021 / T-RO 2023; written from the method's description).

Per scan: the k strongest returns of every azimuth, moved to mid-revolution with the current
velocity; their oriented surface points; the scan's pose by registration against the last
keyframes' surface points; a Kalman filter over the velocity. A keyframe's returns are moved
again once the scan after it is registered: the second half of its revolution with the velocity
to that scan. The map frame is the first scan's pose at its reference time (mid-revolution).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from radarmap import BuildContext, Pose2D, Scan, check_range
from radarmap.se2 import compose, inverse, se2_exp, se2_log, wrap_angle

from .motion import VelocityFilter
from .registration import Registration, register
from .surfaces import Surfaces, k_strongest, returns_at_reference, surface_points

#: Registrations per scan at most after the first, each with the returns moved to mid-revolution
#: by the velocity the previous one found.
RECOMPENSATIONS = 3
#: The velocity has settled when it changes by less than this ([m/s, m/s, rad/s]).
VELOCITY_SETTLED = np.array([0.1, 0.1, 0.01])
#: Without a velocity to gate it (a cold start, a jump in the timestamps), a registration is taken
#: where its support per surface point is at least this share of the last registration's taken.
JUMP_AGREEMENT = 0.5


class Cfear:
    """Radar odometry by registration of oriented surface points (CFEAR).

    Degenerate scans (too few associations, an ill-conditioned registration, a velocity the
    motion model rejects) keep the motion model's prediction and are counted. A scan more than
    ``max_gap_s`` after the last one, or before it (the clock set back, or the last scan's time a
    glitch), is placed by the cold start's search against the keyframes, its returns moved with
    the velocity held before, and restarts the velocity, which the next scan measures again. A
    registration without a velocity to gate it (there, and at a cold start) is taken only where it
    agrees with the keyframes (:data:`JUMP_AGREEMENT`); once locked on, a scan that does not
    leaves the state at the last scan registered. A scan at most ``max_gap_s`` before the last
    one's time, or at the same time (out of order, or stamped again with the same time), is
    placed by a registration from the pose the velocity gives at its time, and leaves the state
    as it was (pose, time, velocity, keyframes). ``report()`` counts them all for run.json
    (``timestamp_jumps`` every kind, ``out_of_order`` the last).
    """

    name: ClassVar[str] = "cfear"

    @dataclass(frozen=True)
    class Params:
        """
        Attributes
        ----------
        k : int
            Returns kept per azimuth: the strongest (CFEAR: 12-40 on Oxford).
        z_min_db : float
            Returns below this power (dB of the scan's linear power) are never kept. Navtech
            counts are 0.5 dB: 30 dB is CFEAR's z_min of 60 counts.
        min_range_m : float
            Returns nearer than this are never kept (the vehicle's own reflections).
        surface_grid_m : float
            r: the grid of the surface points and the radius of their neighbourhoods.
        min_points : int
            Returns a neighbourhood needs to make a surface point.
        max_surface_condition : float
            Neighbourhoods whose covariance has a larger condition number are dropped.
        keyframes : int
            s: the keyframes a scan is registered against.
        keyframe_distance_m, keyframe_angle_deg : float
            A scan becomes a keyframe after this much motion since the last one.
        cost : "point_to_line" or "point_to_point"
            The registration's distance between associated surface points: along the keyframe
            point's normal (CFEAR-1/2), or in the plane (CFEAR-3).
        loss_scale_m : float
            The scale of the Cauchy loss of the distances.
        iterations : int
            Gauss-Newton iterations per association radius, at most.
        min_associations : int
            A registration with fewer associated surface points is degenerate.
        max_condition : float
            A registration whose information matrix has a larger condition number (rotation
            scaled by 10 m) is degenerate.
        max_speed_mps : float
            The cold start searches forward motions up to this speed (over at most
            ``max_gap_s``).
        cold_start_step_m : float
            The spacing of the cold start's initial guesses.
        max_gap_s : float
            Scans further apart than this restart the velocity.
        motion_compensation : bool
            Move returns to mid-revolution with the velocity (where the azimuths' times are known).
        doppler_s : float
            Correct each return's range for the Doppler shift of the radar's chirp with the same
            velocity: a reflector closing at ``u`` m/s is measured ``doppler_s * u`` metres
            nearer (:func:`.surfaces.doppler_corrected_ranges_m`). 0 (the default, and the
            simulator's, whose returns have no Doppler shift): none; 0.049 for the Navtech
            radars (Burnett et al., RA-L 2021, on the Oxford logs among others).
        keyframe_recompensation : bool
            Once the scan after a keyframe is registered, move the keyframe's returns again: the
            first half of its revolution with the velocity from the scan before it (as when it
            was registered), the second half with the velocity to the scan after it (the
            trajectory through the scans' reference poses; where a turn begins or ends within
            its revolution the first velocity held for the whole of it is wrong for one half).
        acceleration_std : tuple of 3 float
            The motion model's process noise: the velocity's random walk, its standard
            deviation after one second (m/s, m/s, rad/s).
        measurement_std : tuple of 3 float
            A registration's velocity uncertainty (m/s, m/s, rad/s).
        """

        k: int = 12
        z_min_db: float = 30.0
        min_range_m: float = 2.5
        surface_grid_m: float = 3.0
        min_points: int = 6
        max_surface_condition: float = 1e4
        keyframes: int = 4
        keyframe_distance_m: float = 1.5
        keyframe_angle_deg: float = 5.0
        cost: Literal["point_to_line", "point_to_point"] = "point_to_line"
        loss_scale_m: float = 0.2
        iterations: int = 12
        min_associations: int = 15
        max_condition: float = 1e5
        max_speed_mps: float = 30.0
        cold_start_step_m: float = 0.5
        max_gap_s: float = 1.0
        motion_compensation: bool = True
        doppler_s: float = 0.0
        keyframe_recompensation: bool = True
        acceleration_std: tuple[float, float, float] = (3.0, 1.0, 0.5)
        measurement_std: tuple[float, float, float] = (0.5, 0.3, 0.05)

        def __post_init__(self) -> None:
            check_range("k", self.k, low=1, high=10_000)
            check_range("min_range_m", self.min_range_m, low=0.0)
            check_range("surface_grid_m", self.surface_grid_m, low=0.0, low_open=True)
            check_range("min_points", self.min_points, low=2)
            check_range("max_surface_condition", self.max_surface_condition, low=1.0)
            check_range("keyframes", self.keyframes, low=1, high=100)
            check_range("keyframe_distance_m", self.keyframe_distance_m, low=0.0)
            check_range("keyframe_angle_deg", self.keyframe_angle_deg, low=0.0)
            check_range("loss_scale_m", self.loss_scale_m, low=0.0, low_open=True)
            check_range("iterations", self.iterations, low=1, high=1000)
            check_range("min_associations", self.min_associations, low=3)
            check_range("max_condition", self.max_condition, low=1.0)
            check_range("max_speed_mps", self.max_speed_mps, low=0.0)
            check_range("cold_start_step_m", self.cold_start_step_m, low=0.0, low_open=True)
            check_range("max_gap_s", self.max_gap_s, low=0.0, low_open=True)
            check_range("doppler_s", self.doppler_s, low=-1.0, high=1.0)
            for name in ("acceleration_std", "measurement_std"):
                value = getattr(self, name)
                if len(value) != 3 or not all(math.isfinite(v) and v > 0 for v in value):
                    raise ValueError(f"{name}: expected three positive numbers, got {list(value)}")

    def __init__(self, params: Params, *, context: BuildContext) -> None:
        self.params = params
        self.velocity = VelocityFilter(params.acceleration_std, params.measurement_std)
        self._keyframes: list[Surfaces] = []
        self._target: Surfaces | None = None
        self._point_to_point = params.cost == "point_to_point"
        self.pose: np.ndarray | None = None           # the last scan's, at its reference time
        self.keyframe_pose: np.ndarray | None = None
        self.reference_us: int | None = None
        self.counts = {"scans": 0, "degenerate": 0, "cold_starts": 0, "timestamp_jumps": 0, "out_of_order": 0,
                       "keyframes": 0}
        self._surface_total = 0
        self._association_total = 0
        # the geometry and returns of a keyframe made before any velocity was known (the first
        # scan, or one the odometry started again from), until the cold start has found the
        # velocity that compensates it: (azimuths_rad, ranges_m, returns, dt_s)
        self._first_scan: tuple[np.ndarray, np.ndarray, tuple, np.ndarray | None] | None = None
        # the support per surface point of the last registration taken (see _agrees)
        self._support_share: float | None = None
        # the last keyframe's geometry, returns, azimuth times and velocity, while it waits for the
        # next scan's pose to move its returns again: (azimuths_rad, ranges_m, returns, dt_s, velocity)
        self._pending: tuple[np.ndarray, np.ndarray, tuple, np.ndarray, np.ndarray] | None = None

    # -- per scan -------------------------------------------------------------------------

    def estimate(self, scan: Scan) -> Scan:
        """The scan with its poses per azimuth in the map frame (the first scan's).

        Parameters
        ----------
        scan : Scan

        Returns
        -------
        Scan
            ``pose`` at ``timestamp_us`` and ``azimuth_poses``; the power unchanged.
        """
        p = self.params
        reference_us, dt_s = reference_time(scan)
        self.counts["scans"] += 1
        if self.pose is None:
            return self._first(scan, reference_us, dt_s)
        gap_s = (reference_us - self.reference_us) * 1e-6
        jump = not (0.0 < gap_s <= p.max_gap_s)
        if jump:
            self.counts["timestamp_jumps"] += 1
        if -p.max_gap_s <= gap_s <= 0.0:
            return self._out_of_order(scan, gap_s, reference_us, dt_s)
        held = self.velocity.velocity            # the last estimate, kept while the velocity restarts
        if jump:
            # more than max_gap_s ahead, or behind (the clock set back, or the last scan's time a
            # glitch): the car is searched for, its returns moved with the velocity held before (a
            # jump of the clock does not change the car's speed), and the velocity measured again
            # from the next step, whose time is known
            self.velocity.started = False
        step_s = p.max_gap_s if jump else gap_s
        if self.velocity.started:
            self.velocity.predict(step_s)
        velocity = self.velocity.velocity if self.velocity.started else np.zeros(3)
        predicted = compose(self.pose, se2_exp(velocity * step_s))
        compensating = p.motion_compensation and dt_s is not None
        used = (held if jump else velocity) if compensating else np.zeros(3)
        returns = self._returns(scan)
        surfaces = self._surfaces(scan.azimuths_rad, scan.ranges_m, returns, dt_s, used)
        target = self._target_surfaces()
        radii = (2.0 * p.surface_grid_m, p.surface_grid_m)
        if self.velocity.started:
            result = self._register(surfaces, target, predicted, radii)
        else:
            result = self._cold_start(surfaces, target, step_s, radii)
        # the velocity the registration found moves the returns to mid-revolution better than the
        # prediction where a turn begins or ends (and on the second scan, the first scan's too)
        for _ in range(RECOMPENSATIONS if compensating and not jump else 0):
            if result is None or not self._usable(result):
                break
            found = se2_log(compose(inverse(self.pose), result.pose)) / step_s
            if np.all(np.abs(found - used) <= VELOCITY_SETTLED):
                break
            used = found
            if self._first_scan is not None:
                first = self._surfaces(*self._first_scan, found)
                self._keyframes = [first.moved(self.keyframe_pose) if np.any(self.keyframe_pose) else first]
                self._target = None
                target = self._target_surfaces()
            moved = self._surfaces(scan.azimuths_rad, scan.ranges_m, returns, dt_s, used)
            again = self._register(moved, target, result.pose, radii)
            if not self._usable(again):
                break
            result, surfaces = again, moved
        self._first_scan = None
        self._surface_total += len(surfaces)
        pose, along = predicted, velocity
        registered = False
        if jump:
            # no velocity gate here: a registration agreeing with the keyframes far less than the
            # last accepted one (a scan of noise) is not taken, and the map stays
            if result is not None and self._usable(result) and self._agrees(result, surfaces):
                pose, along, registered = result.pose, used, True
                self._association_total += result.associations
            else:
                self.counts["degenerate"] += 1
        elif result is not None and self._usable(result):
            measured = recompensation_velocity(self.pose, result.pose, step_s)
            if not self.velocity.started and self._agrees(result, surfaces):
                self.velocity.start(measured, p.measurement_std)
                self.counts["cold_starts"] += 1
                pose, along, registered = result.pose, measured, True
            elif not self.velocity.started:
                self.counts["degenerate"] += 1
            elif self.velocity.update(measured):
                pose, along, registered = result.pose, measured, True
            else:
                self.counts["degenerate"] += 1
            self._association_total += result.associations
        else:
            self.counts["degenerate"] += 1
        pose = np.array([pose[0], pose[1], float(wrap_angle(pose[2]))])
        if not registered and not self.velocity.started and self._support_share is not None:
            # lost after it had locked on (a jump whose scan, or the next, did not register): the
            # state stays at the last scan registered, whose keyframes the next scan is searched
            # against, from its time (a jump again after max_gap_s); this scan is placed where
            # the velocity held puts it, where its time allows
            if 0.0 < gap_s <= p.max_gap_s:
                pose, along = compose(self.pose, se2_exp(held * gap_s)), held
            return self._with_poses(scan, np.array([pose[0], pose[1], float(wrap_angle(pose[2]))]), reference_us,
                                    dt_s, along)
        if registered:
            self._support_share = result.support / max(len(surfaces), 1)
        self.pose, self.reference_us = pose, reference_us
        if not self.velocity.started and not jump and len(surfaces):
            # no cold start from these keyframes before any registration (too few points): the
            # next scan starts again from this one
            self._keyframes, self.keyframe_pose = [], None
        if self._pending is not None and registered and not jump:
            self._recompensate_keyframe(pose, step_s)
        self._pending = None
        made_keyframe = self._keyframe_if_moved(surfaces, pose)
        if made_keyframe and not self.velocity.started and not jump:
            # the only keyframe, its returns not moved: moved once the next scan finds the velocity
            self._first_scan = (np.asarray(scan.azimuths_rad), np.asarray(scan.ranges_m), returns, dt_s)
        elif made_keyframe and compensating and p.keyframe_recompensation:
            self._pending = (np.asarray(scan.azimuths_rad), np.asarray(scan.ranges_m), returns, dt_s, along)
        return self._with_poses(scan, pose, reference_us, dt_s, along)

    def _out_of_order(self, scan: Scan, gap_s: float, reference_us: int, dt_s: np.ndarray | None) -> Scan:
        """A scan at or at most ``max_gap_s`` before the last one's time (``gap_s <= 0``):
        registered from where the velocity puts it, against the keyframes; the state is not
        changed."""
        p = self.params
        self.counts["out_of_order"] += 1
        velocity = self.velocity.velocity if self.velocity.started else np.zeros(3)
        pose = compose(self.pose, se2_exp(velocity * gap_s))
        used = velocity if p.motion_compensation and dt_s is not None else np.zeros(3)
        surfaces = self._surfaces(scan.azimuths_rad, scan.ranges_m, self._returns(scan), dt_s, used)
        self._surface_total += len(surfaces)
        target = self._target_surfaces()
        result = None
        if len(surfaces) >= 3 and len(target) >= 3:
            result = self._register(surfaces, target, pose, (2.0 * p.surface_grid_m, p.surface_grid_m))
        if result is not None and self._usable(result):
            pose = result.pose
            self._association_total += result.associations
        else:
            self.counts["degenerate"] += 1
        pose = np.array([pose[0], pose[1], float(wrap_angle(pose[2]))])
        return self._with_poses(scan, pose, reference_us, dt_s, velocity)

    def _recompensate_keyframe(self, pose: np.ndarray, step_s: float) -> None:
        """Move the last keyframe's returns again now that the scan after it (at ``pose``,
        ``step_s`` seconds on) is registered: the second half of its revolution with the velocity
        to that pose. Nothing changes where that velocity is within :data:`VELOCITY_SETTLED` of
        the first."""
        azimuths_rad, ranges_m, returns, dt_s, before = self._pending
        after = recompensation_velocity(self.keyframe_pose, pose, step_s)
        if np.all(np.abs(after - before) <= VELOCITY_SETTLED):
            return
        surfaces = self._surfaces(azimuths_rad, ranges_m, returns, dt_s, halves_velocity(dt_s, before, after))
        if len(surfaces) >= 3:
            self._keyframes = [*self._keyframes[:-1], surfaces.moved(self.keyframe_pose)]
            self._target = None

    def _first(self, scan: Scan, reference_us: int, dt_s: np.ndarray | None) -> Scan:
        self.pose, self.reference_us = np.zeros(3), reference_us
        returns = self._returns(scan)
        surfaces = self._surfaces(scan.azimuths_rad, scan.ranges_m, returns, dt_s, np.zeros(3))
        self._surface_total += len(surfaces)
        if len(surfaces):
            self._add_keyframe(surfaces, self.pose)
            self._first_scan = (np.asarray(scan.azimuths_rad), np.asarray(scan.ranges_m), returns, dt_s)
        return self._with_poses(scan, self.pose, reference_us, dt_s, np.zeros(3))

    def _returns(self, scan: Scan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The scan's k strongest returns: azimuth and bin indices, and weights (1 + dB above z_min)."""
        p = self.params
        azimuth, bins, excess_db = k_strongest(scan.power, scan.ranges_m, p.k, p.z_min_db, p.min_range_m)
        return azimuth, bins, 1.0 + excess_db

    def _surfaces(self, azimuths_rad: np.ndarray, ranges_m: np.ndarray,
                  returns: tuple[np.ndarray, np.ndarray, np.ndarray], dt_s: np.ndarray | None,
                  velocity: np.ndarray) -> Surfaces:
        p = self.params
        azimuth, bins, weights = returns
        points = returns_at_reference(azimuths_rad, ranges_m, azimuth, bins, dt_s, velocity, doppler_s=p.doppler_s)
        return surface_points(points, weights, p.surface_grid_m, p.min_points, p.max_surface_condition)

    def _register(self, surfaces: Surfaces, target: Surfaces, initial: np.ndarray, radii: tuple[float, ...],
                  iterations: int | None = None) -> Registration:
        p = self.params
        return register(surfaces, target, initial, radii, loss_scale_m=p.loss_scale_m,
                        point_to_point=self._point_to_point,
                        iterations=p.iterations if iterations is None else iterations)

    def _agrees(self, result: Registration, surfaces: Surfaces) -> bool:
        """Whether a registration without a velocity to gate it (a cold start, or after a jump in
        the timestamps) agrees with the keyframes at least :data:`JUMP_AGREEMENT` as well, per
        surface point, as the last registration taken (any, before the first)."""
        if self._support_share is None:
            return True
        return result.support / max(len(surfaces), 1) >= JUMP_AGREEMENT * self._support_share

    def _usable(self, result: Registration) -> bool:
        p = self.params
        return (result.associations >= p.min_associations and result.condition <= p.max_condition
                and bool(np.all(np.isfinite(result.pose))))

    def _cold_start(self, surfaces: Surfaces, target: Surfaces, step_s: float,
                    radii: tuple[float, float]) -> Registration | None:
        """The best registration from guesses spaced along the heading, up to the largest speed."""
        p = self.params
        if len(target) < 3 or len(surfaces) < 3:
            return None
        # after a jump the car may be anywhere: the search stays within max_gap_s of driving
        reach_m = p.max_speed_mps * min(step_s, p.max_gap_s)
        best = None
        wide = (2.0 * radii[0],)
        for forward_m in np.arange(0.0, reach_m + 1e-9, p.cold_start_step_m):
            for sign in ((1.0,) if forward_m == 0 else (1.0, -1.0)):
                guess = compose(self.pose, np.array([sign * forward_m, 0.0, 0.0]))
                coarse = self._register(surfaces, target, guess, wide, iterations=4)
                if best is None or coarse.support > best.support:
                    best = coarse
        if best is None:
            return None
        return self._register(surfaces, target, best.pose, radii)

    def _target_surfaces(self) -> Surfaces:
        """The keyframes' surface points, in the map frame."""
        if self._target is None:
            self._target = Surfaces.concatenate(self._keyframes)
        return self._target

    def _keyframe_if_moved(self, surfaces: Surfaces, pose: np.ndarray) -> bool:
        """Make the scan a keyframe if it has moved far enough from the last; whether it did."""
        p = self.params
        if self.keyframe_pose is None:
            if len(surfaces):
                self._add_keyframe(surfaces, pose)
                return True
            return False
        moved = compose(inverse(self.keyframe_pose), pose)
        if len(surfaces) and (math.hypot(moved[0], moved[1]) >= p.keyframe_distance_m
                              or abs(math.degrees(moved[2])) >= p.keyframe_angle_deg):
            self._add_keyframe(surfaces, pose)
            return True
        return False

    def _add_keyframe(self, surfaces: Surfaces, pose: np.ndarray) -> None:
        self._keyframes = [*self._keyframes, surfaces.moved(pose)][-self.params.keyframes:]
        self.keyframe_pose = pose.copy()
        self._target = None
        self.counts["keyframes"] += 1

    @staticmethod
    def _with_poses(scan: Scan, pose: np.ndarray, reference_us: int, dt_s: np.ndarray | None,
                    velocity: np.ndarray) -> Scan:
        # a copy with new poses: the power, checked when the scan was made, is not checked again
        out = copy.copy(scan)
        for name, value in poses_along(pose, velocity, reference_us, dt_s, scan.timestamp_us).items():
            object.__setattr__(out, name, value)
        return out

    # -- run.json and checkpoints ---------------------------------------------------------

    def report(self) -> dict[str, Any]:
        """What run.json records: scans, degenerate scans (the fallback to the motion model),
        cold starts, timestamp jumps, rejected velocities, keyframes, mean surface points and
        associations per scan."""
        scans = max(self.counts["scans"], 1)
        return {**self.counts, "velocity_rejected": self.velocity.rejected,
                "mean_surface_points": round(self._surface_total / scans, 1),
                "mean_associations": round(self._association_total / scans, 1),
                "velocity": [round(float(v), 4) for v in self.velocity.velocity]}

    def checkpoint_state(self) -> dict[str, Any]:
        state: dict[str, Any] = {f"velocity_{k}": v for k, v in self.velocity.state().items()}
        for name, value in (("pose", self.pose), ("keyframe_pose", self.keyframe_pose)):
            if value is not None:
                state[name] = value
        if self.reference_us is not None:
            state["reference_us"] = int(self.reference_us)
        if self._support_share is not None:
            state["support_share"] = float(self._support_share)
        state["keyframe_sizes"] = np.array([len(k) for k in self._keyframes], dtype=np.int64)
        keyframes = Surfaces.concatenate(self._keyframes)
        state.update(keyframe_points=keyframes.points, keyframe_normals=keyframes.normals,
                     keyframe_weights=keyframes.weights)
        if self._first_scan is not None:
            azimuths_rad, ranges_m, (azimuth, bins, weights), dt_s = self._first_scan
            state.update(first_azimuths_rad=azimuths_rad, first_ranges_m=ranges_m, first_return_azimuths=azimuth,
                         first_return_bins=bins, first_return_weights=weights)
            if dt_s is not None:
                state["first_dt_s"] = dt_s
        if self._pending is not None:
            azimuths_rad, ranges_m, (azimuth, bins, weights), dt_s, velocity = self._pending
            state.update(pending_azimuths_rad=azimuths_rad, pending_ranges_m=ranges_m, pending_return_azimuths=azimuth,
                         pending_return_bins=bins, pending_return_weights=weights, pending_dt_s=dt_s,
                         pending_velocity=velocity)
        state.update({f"count_{k}": v for k, v in self.counts.items()},
                     surface_total=self._surface_total, association_total=self._association_total)
        return state

    def restore_state(self, state: dict[str, Any]) -> None:
        self.velocity.restore({k[len("velocity_"):]: v for k, v in state.items() if k.startswith("velocity_")})
        self.pose = np.asarray(state["pose"], dtype=float) if "pose" in state else None
        self.keyframe_pose = np.asarray(state["keyframe_pose"], dtype=float) if "keyframe_pose" in state else None
        self.reference_us = int(state["reference_us"]) if "reference_us" in state else None
        self._support_share = float(state["support_share"]) if "support_share" in state else None
        ends = np.cumsum(np.asarray(state["keyframe_sizes"], dtype=np.int64))
        starts = ends - np.asarray(state["keyframe_sizes"], dtype=np.int64)
        points, normals, weights = (np.asarray(state[k]) for k in ("keyframe_points", "keyframe_normals",
                                                                     "keyframe_weights"))
        self._keyframes = [Surfaces(points[a:b].reshape(-1, 2), normals[a:b].reshape(-1, 2), weights[a:b])
                           for a, b in zip(starts, ends)]
        self._target = None
        self._first_scan = None
        if "first_azimuths_rad" in state:
            returns = tuple(np.asarray(state[k]) for k in ("first_return_azimuths", "first_return_bins",
                                                           "first_return_weights"))
            dt_s = np.asarray(state["first_dt_s"], dtype=float) if "first_dt_s" in state else None
            self._first_scan = (np.asarray(state["first_azimuths_rad"], dtype=float),
                                np.asarray(state["first_ranges_m"], dtype=float), returns, dt_s)
        self._pending = None
        if "pending_azimuths_rad" in state:
            returns = tuple(np.asarray(state[k]) for k in ("pending_return_azimuths", "pending_return_bins",
                                                           "pending_return_weights"))
            self._pending = (np.asarray(state["pending_azimuths_rad"], dtype=float),
                             np.asarray(state["pending_ranges_m"], dtype=float), returns,
                             np.asarray(state["pending_dt_s"], dtype=float),
                             np.asarray(state["pending_velocity"], dtype=float))
        self.counts = {k: int(state.get(f"count_{k}", 0)) for k in self.counts}    # out_of_order: since 2026-12
        self._surface_total, self._association_total = int(state["surface_total"]), int(state["association_total"])


def reference_time(scan: Scan) -> tuple[int, np.ndarray | None]:
    """A scan's reference time (mid-revolution, as :func:`radarmap.trajectory.reference_pose`
    takes it) and each azimuth's time after it in seconds (None where the azimuths' times are
    unknown: the reference time is then the scan's own)."""
    times = scan.azimuth_timestamps_us
    if times is None or len(times) < 2:
        return int(scan.timestamp_us), None
    times = np.asarray(times, dtype=np.int64)
    reference_us = (int(times.min()) + int(times.max())) // 2
    return reference_us, (times - reference_us) * 1e-6


def recompensation_velocity(keyframe_pose: np.ndarray, next_pose: np.ndarray, step_s: float) -> np.ndarray:
    """The constant body-frame velocity that moves one scan's reference pose to a later one's
    (a registration's measured velocity, and a keyframe's to the scan after it).

    Parameters
    ----------
    keyframe_pose, next_pose : ndarray, shape (3,)
        ``T_map_sensor`` at the two reference times.
    step_s : float
        The time between them, > 0.

    Returns
    -------
    ndarray, shape (3,)
        ``[v_x_mps, v_y_mps, omega_radps]``.
    """
    return se2_log(compose(inverse(keyframe_pose), next_pose)) / step_s


def halves_velocity(dt_s: np.ndarray, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Each azimuth's velocity for a revolution whose first half (before its reference time)
    moved with ``before`` and whose second half with ``after``.

    Parameters
    ----------
    dt_s : ndarray, shape (n_azimuths,)
        The azimuths' times after the reference time.
    before, after : ndarray, shape (3,)
        ``[v_x_mps, v_y_mps, omega_radps]``.

    Returns
    -------
    ndarray, shape (n_azimuths, 3)
    """
    return np.where(np.asarray(dt_s)[:, None] < 0.0, np.asarray(before)[None, :], np.asarray(after)[None, :])


def poses_along(pose: np.ndarray, velocity: np.ndarray, reference_us: int, dt_s: np.ndarray | None,
                timestamp_us: int) -> dict[str, Any]:
    """A scan's ``pose`` (at ``timestamp_us``) and ``azimuth_poses`` for its reference pose and
    a constant velocity over the revolution.

    Parameters
    ----------
    pose : ndarray, shape (3,)
        ``T_map_sensor`` at the reference time.
    velocity : ndarray, shape (3,)
        Body-frame ``[v_x_mps, v_y_mps, omega_radps]``.
    reference_us : int
    dt_s : ndarray, shape (n_azimuths,), or None
        The azimuths' times after the reference time; None: every azimuth at ``pose``.
    timestamp_us : int
        The scan's own time.

    Returns
    -------
    dict
        ``pose`` (a :class:`radarmap.Pose2D`) and ``azimuth_poses`` (shape (n_azimuths, 3) or None).
    """
    at_stamp = compose(pose, se2_exp(velocity * ((timestamp_us - reference_us) * 1e-6)))
    if dt_s is None:
        return {"pose": Pose2D(*map(float, pose)), "azimuth_poses": None}
    return {"pose": Pose2D(*map(float, at_stamp)), "azimuth_poses": compose(pose, se2_exp(dt_s[:, None] * velocity))}
