"""quadwbg_ms/robot."""
