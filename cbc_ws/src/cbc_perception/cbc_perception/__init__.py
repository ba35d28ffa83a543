"""cbc_perception."""
