"""quadwbg_ms/rl."""
