"""The base_5d lag/noise fit recovers known parameters; base_5d uses the fitted lag."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from quadwbg_ms.control.base5d import Base5DControllerConfig
from quadwbg_ms.control.base5d_fit import fit_lag_and_noise, lag_response
from quadwbg_ms.control.base5d_fitted import FITTED_LAG_TAU_S
from quadwbg_ms.control.commands import sample_commands


def test_fit_recovers_a_known_lag_and_noise():
    rng = np.random.default_rng(0)
    episodes = []
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        steps = sample_commands(4, generator=gen).numpy()
        command = np.repeat(steps, 100, axis=0)  # a new command every 2 s
        clean = lag_response(command, command[0], 0.3, 0.02)
        noise = rng.normal(0.0, [0.05, 0.05, 0.1, 0.005, 0.01], size=clean.shape)
        episodes.append((command, clean + noise))
    fit = fit_lag_and_noise(episodes)
    assert fit.lag_tau_s == pytest.approx(0.3, abs=0.03)
    np.testing.assert_allclose(fit.noise_std, [0.05, 0.05, 0.1, 0.005, 0.01], rtol=0.15)


def test_base5d_defaults_to_the_fitted_lag():
    assert Base5DControllerConfig().lag_tau_s == FITTED_LAG_TAU_S
