"""quadwbg_ms/reach."""
