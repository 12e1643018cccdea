"""External disturbance wrench on the MP, body frame, seeded and reproducible.

Sum of three parts (each optional, see ``[disturbance]`` in the scenario):
- constant force and torque;
- a mean-reverting random walk (Ornstein-Uhlenbeck) per component: over a step dt the
  increment has std sigma sqrt(dt), and the walk decays with time constant tau;
- gusts: Poisson arrivals at ``gust_rate_per_s``; each gust is a (1 - cos) pulse of
  ``gust_duration_s`` in a uniformly random direction, peaking at the given force and
  torque. The schedule is drawn up front from the seed, so it does not depend on dt.
"""

from __future__ import annotations

import numpy as np


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


class DisturbanceModel:
    def __init__(self, config, duration_s: float, seed: int):
        self.c = config
        rng = np.random.default_rng([seed, 0xD157])
        self._rng = np.random.default_rng([seed, 0x3A1C])
        self._walk = np.zeros(6)
        self._constant = np.concatenate([config.force_constant_n, config.torque_constant_nm])
        self._sigma = np.repeat(
            [config.force_random_walk_n_per_sqrt_s, config.torque_random_walk_nm_per_sqrt_s], 3
        )
        self._walking = bool(np.any(self._sigma))
        self._gusts: list[tuple[float, np.ndarray]] = []
        if config.gust_rate_per_s > 0.0:
            t = rng.exponential(1.0 / config.gust_rate_per_s)
            while t < duration_s:
                peak = np.concatenate(
                    [
                        config.gust_force_peak_n * _random_unit(rng),
                        config.gust_torque_peak_nm * _random_unit(rng),
                    ]
                )
                self._gusts.append((t, peak))
                t += rng.exponential(1.0 / config.gust_rate_per_s)

    @property
    def active(self) -> bool:
        return bool(np.any(self._constant) or np.any(self._sigma) or self._gusts)

    def step(self, t_s: float, dt_s: float) -> np.ndarray:
        """Disturbance wrench (F in N, tau in N m; MP body frame) held over [t, t + dt)."""
        if self._walking:
            decay = np.exp(-dt_s / self.c.walk_time_constant_s)
            self._walk = decay * self._walk + self._sigma * np.sqrt(dt_s) * self._rng.normal(size=6)
        d = self._constant + self._walk
        T = self.c.gust_duration_s
        for t0, peak in self._gusts:
            if t0 <= t_s < t0 + T:
                d = d + peak * 0.5 * (1.0 - np.cos(2.0 * np.pi * (t_s - t0) / T))
        return d
