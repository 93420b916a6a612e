"""``wam-data`` subcommands: each module here defines ``register(subparsers)`` (see :mod:`data.cli`)."""
