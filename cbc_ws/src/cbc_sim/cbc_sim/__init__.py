"""cbc_sim."""
