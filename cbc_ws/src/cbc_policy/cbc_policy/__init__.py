"""cbc_policy."""
