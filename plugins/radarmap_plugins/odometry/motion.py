"""CFEAR's motion model (method.md 10, step 6): the sensor's velocity in its own frame,
``[v_x_mps, v_y_mps, omega_radps]``, constant from scan to scan, smoothed by a Kalman filter
(filterpy's ``KalmanFilter``) whose measurements are the registrations' velocities. A
measurement whose innovation is implausible (Mahalanobis distance above the gate) is rejected.
"""

from __future__ import annotations

import numpy as np

#: A velocity measurement is rejected beyond this Mahalanobis distance (chi-square, 3 degrees
#: of freedom: 1 - 1e-6 is 30.7; the gate is its square root).
GATE = float(np.sqrt(30.66))


class VelocityFilter:
    """A random-walk Kalman filter over the body-frame velocity.

    Parameters
    ----------
    acceleration_std : tuple of 3 float
        The process noise: the velocity as a random walk, each component's standard deviation
        after one second (m/s, m/s, rad/s; its variance grows in proportion to the time).
    measurement_std : tuple of 3 float
        Standard deviations of a registration's velocity (m/s, m/s, rad/s).
    """

    def __init__(self, acceleration_std: tuple[float, float, float], measurement_std: tuple[float, float, float]) -> None:
        from filterpy.kalman import KalmanFilter

        self.acceleration_var = np.square(np.asarray(acceleration_std, dtype=float))
        self.kalman = KalmanFilter(dim_x=3, dim_z=3)
        self.kalman.F = np.eye(3)
        self.kalman.H = np.eye(3)
        self.kalman.R = np.diag(np.square(np.asarray(measurement_std, dtype=float)))
        self.started = False
        self.rejected = 0

    @property
    def velocity(self) -> np.ndarray:
        """The current estimate, shape (3,) (zero before the first measurement)."""
        return self.kalman.x.ravel().copy()

    def start(self, velocity: np.ndarray, std: tuple[float, float, float]) -> None:
        """Set the velocity (the cold start's) with a standard deviation per component."""
        self.kalman.x = np.asarray(velocity, dtype=float).reshape(3, 1).copy()
        self.kalman.P = np.diag(np.square(np.asarray(std, dtype=float)))
        self.started = True

    def predict(self, dt_s: float) -> None:
        """Let ``dt_s`` seconds pass: the velocity's uncertainty grows."""
        self.kalman.Q = np.diag(self.acceleration_var * max(dt_s, 0.0))
        self.kalman.predict()

    def update(self, velocity: np.ndarray) -> bool:
        """Take a registration's velocity; return False (and count it) if the gate rejects it."""
        z = np.asarray(velocity, dtype=float).reshape(3, 1)
        innovation = z - self.kalman.H @ self.kalman.x
        covariance = self.kalman.H @ self.kalman.P @ self.kalman.H.T + self.kalman.R
        distance = float(np.sqrt((innovation.T @ np.linalg.solve(covariance, innovation)).item()))
        if not np.isfinite(distance) or distance > GATE:
            self.rejected += 1
            return False
        self.kalman.update(z)
        return True

    def state(self) -> dict[str, np.ndarray]:
        return {"x": self.kalman.x.ravel().copy(), "P": self.kalman.P.copy(),
                "started": np.array(self.started), "rejected": np.array(self.rejected)}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        self.kalman.x = np.asarray(state["x"], dtype=float).reshape(3, 1).copy()
        self.kalman.P = np.asarray(state["P"], dtype=float).copy()
        self.started = bool(state["started"])
        self.rejected = int(state["rejected"])
