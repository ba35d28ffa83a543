"""cbc_estimation."""
