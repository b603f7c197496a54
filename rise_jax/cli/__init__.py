"""The ``rise-jax`` command line: :mod:`rise_jax.cli.main` is the entry point, one module per
library subcommand beside it, and :mod:`rise_jax.cli.common` holds what they share."""
