"""quadwbg_ms/control."""
