"""The measurement model p(z | x) of the filter's correction step (paper §4: the authors' 1-D sensor).

    from shared.filter import GaussianMeasurement
    measurement = GaussianMeasurement(std=0.05, outlier_weight=0.05, periodic={2: (-np.pi, np.pi)})
    log_w = measurement.logpdf(z, particles)         # (Np,) log p(z | x_i), the correction's weights
    z = measurement.sample(x, rng)                   # one simulated reading of the true state x
"""

from __future__ import annotations

import numpy as np

from shared.periodic import min_image, period_table, wrap

_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


class GaussianMeasurement:
    """``p(z|x) = (1 − ε)·Π_d N(z_d; x_d, std_d²) + ε·Π_d N(z_d; c_d, outlier_std_d²)``.

    The defaults are the model of the authors' 1-D code (P_measure_model.m), whose outlier component is a
    sensor that sometimes returns ``c`` regardless of the pose: ε = 0.05, c = 0 and the *variances* 0.05 and
    0.001 (``mvnpdf``'s third argument is a covariance), i.e. std √0.05 and outlier std √0.001. Residuals on
    periodic dimensions are wrapped to ``[−P/2, P/2)``. ``outlier_weight=0`` gives a plain diagonal Gaussian.
    """

    def __init__(self, std=0.05**0.5, outlier_weight=0.05, outlier_center=0.0, outlier_std=0.001**0.5,
                 periodic=None):
        self.std = std
        self.outlier_weight = outlier_weight
        self.outlier_center = outlier_center
        self.outlier_std = outlier_std
        self.periodic = periodic

    def _parameters(self, n_dims: int):
        std = np.broadcast_to(np.asarray(self.std, dtype=float), (n_dims,))
        out_std = np.broadcast_to(np.asarray(self.outlier_std, dtype=float), (n_dims,))
        center = np.broadcast_to(np.asarray(self.outlier_center, dtype=float), (n_dims,))
        eps = float(self.outlier_weight)
        if not (np.all(std > 0) and np.all(out_std > 0) and np.all(np.isfinite(center)) and 0.0 <= eps < 1.0):
            raise ValueError(
                "measurement model needs positive std and outlier_std, a finite outlier_center and "
                f"0 <= outlier_weight < 1; got std={self.std}, outlier_std={self.outlier_std}, "
                f"outlier_center={self.outlier_center}, outlier_weight={self.outlier_weight}"
            )
        return std, out_std, center, eps

    def _residual(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return min_image(a - b, period_table(self.periodic, np.shape(a)[-1])[0])

    def logpdf(self, z, X) -> np.ndarray:
        """``log p(z | x_i)`` for one measurement z (d,) and particle states X (Np, d) -> (Np,)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        z = np.asarray(z, dtype=float).reshape(-1)
        if z.shape != (X.shape[1],) or not np.all(np.isfinite(z)):
            raise ValueError(f"measurement must be {X.shape[1]} finite numbers, got {z.tolist()}")
        std, out_std, center, eps = self._parameters(X.shape[1])
        r = self._residual(z[None, :], X) / std
        log_main = -0.5 * np.sum(r * r, axis=1) - np.sum(np.log(std)) - X.shape[1] * _LOG_SQRT_2PI
        if eps == 0.0:
            return log_main
        ro = self._residual(z, center) / out_std
        log_outlier = -0.5 * np.sum(ro * ro) - np.sum(np.log(out_std)) - X.shape[1] * _LOG_SQRT_2PI
        return np.logaddexp(np.log1p(-eps) + log_main, np.log(eps) + log_outlier)

    def sample(self, x, rng: np.random.Generator) -> np.ndarray:
        """One measurement of the true state x (d,): an outlier with probability ε, else x plus Gaussian noise."""
        x = np.asarray(x, dtype=float).reshape(-1)
        std, out_std, center, eps = self._parameters(x.size)
        outlier = rng.random() < eps
        noise = rng.standard_normal(x.size)
        z = center + out_std * noise if outlier else x + std * noise
        return wrap(z, *period_table(self.periodic, x.size))
