"""Fit of the ``base_5d`` mode's lag time constant and tracking noise to the legged controller.

The ``base_5d`` mode (:mod:`quadwbg_ms.control.base5d`) applies ``c_applied <- c_applied +
(1 - exp(-dt / tau)) (c - c_applied)`` plus Gaussian noise of ``noise_std`` per dimension. Here
``tau`` is chosen by grid search to minimise the range-normalised squared error between that
lag model (driven by the commands) and the 5D quantities the legged robot achieved, over all
dimensions and episodes together; ``noise_std`` is the standard deviation of what the lag model
leaves unexplained (mostly the trot's within-cycle oscillation), per dimension.

The fitted numbers live in :mod:`quadwbg_ms.control.base5d_fitted` (with their provenance);
refit with ``fit_lag_and_noise`` on the ``loco_traces.npz`` that ``quadwbg eval loco`` writes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadwbg_ms.control.base5d import COMMAND_HIGH, COMMAND_LOW
from quadwbg_ms.control.base5d_fitted import FITTED_LAG_TAU_S, FITTED_NOISE_STD, FITTED_PER_DIM_TAU_S


@dataclass
class LagFit:
    """Result of :func:`fit_lag_and_noise`."""

    lag_tau_s: float
    noise_std: tuple[float, float, float, float, float]
    per_dim_tau_s: tuple[float, float, float, float, float]
    normalized_rmse: float
    """Range-normalised RMS error of the lag model at the fitted tau."""
    samples: int


def lag_response(command: np.ndarray, initial: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    """First-order lag of a command sequence. (T, D), (D,) -> (T, D)"""
    alpha = 1.0 - np.exp(-dt_s / tau_s)
    out = np.empty_like(command)
    y = initial.astype(float).copy()
    for t in range(len(command)):
        y = y + alpha * (command[t] - y)
        out[t] = y
    return out


def load_traces(npz_path) -> list[tuple[np.ndarray, np.ndarray]]:
    """(command, achieved) pairs from the ``loco_traces.npz`` of ``quadwbg eval loco``."""
    data = np.load(npz_path)
    keys = sorted({k.split("_")[0] for k in data.files}, key=lambda k: int(k[2:]))
    return [(data[f"{k}_command"], data[f"{k}_achieved"]) for k in keys]


def fit_lag_and_noise(episodes: list[tuple[np.ndarray, np.ndarray]], dt_s: float = 0.02,
                      taus_s: np.ndarray | None = None) -> LagFit:
    """Fit tau and the noise std to (command (T, 5), achieved (T, 5)) pairs of episodes."""
    taus_s = np.arange(0.02, 1.0, 0.01) if taus_s is None else taus_s
    scale = (COMMAND_HIGH - COMMAND_LOW).astype(float)

    def residuals(tau: float) -> np.ndarray:
        return np.concatenate([ach - lag_response(cmd, ach[0], tau, dt_s) for cmd, ach in episodes])

    losses = np.array([((residuals(t) / scale) ** 2).mean(axis=0) for t in taus_s])  # (K, 5)
    best = int(np.argmin(losses.mean(axis=1)))
    per_dim = tuple(float(taus_s[int(np.argmin(losses[:, d]))]) for d in range(5))
    res = residuals(float(taus_s[best]))
    return LagFit(lag_tau_s=float(taus_s[best]), noise_std=tuple(float(s) for s in res.std(axis=0)),
                  per_dim_tau_s=per_dim, normalized_rmse=float(np.sqrt(losses[best].mean())), samples=len(res))


__all__ = ["FITTED_LAG_TAU_S", "FITTED_NOISE_STD", "FITTED_PER_DIM_TAU_S", "LagFit", "fit_lag_and_noise",
           "lag_response", "load_traces"]
