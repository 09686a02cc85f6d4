"""Fitted ``base_5d`` lag and noise (pure constants; fitted by :mod:`quadwbg_ms.control.base5d_fit`).

Source: ``quadwbg eval loco`` traces of the legged model-based controller
(:mod:`quadwbg_ms.control.model_based`), 20 episodes x 20 s (seeds 0-19, 20 000 steps at
50 Hz), commands resampled every 5 s by ``quadwbg_ms.control.commands``, arm moving to random
targets, nominal dynamics, flat ground. One joint tau minimises the range-normalised squared
error of the lag model over all five dimensions (normalised RMSE 0.103); the per-dimension
optimum is listed for reference. The noise is the residual std of the lag model at the joint
tau: it is dominated by the trot's within-cycle oscillation (velocities) and by the legged
controller's rate-limited posture changes (height, pitch), not by white noise.
"""

FITTED_LAG_TAU_S = 0.28
"""First-order lag (s), all five dimensions jointly."""
FITTED_PER_DIM_TAU_S = (0.21, 0.20, 0.29, 0.35, 0.38)
"""Lag fitted per dimension alone: vx, vy, yaw rate, height, pitch (s)."""
FITTED_NOISE_STD = (0.103, 0.127, 0.327, 0.018, 0.046)
"""Residual std per dimension: vx, vy (m/s), yaw rate (rad/s), height (m), pitch (rad)."""

__all__ = ["FITTED_LAG_TAU_S", "FITTED_NOISE_STD", "FITTED_PER_DIM_TAU_S"]
