"""cli: the `v2f` command, a thin face over the library."""
