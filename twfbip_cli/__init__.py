"""The `twfbip` command line: the application layer over twfbip_jax, sysid and experiments."""
