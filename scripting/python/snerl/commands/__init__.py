"""Subcommands of the ``snerl`` command line, one module each (see :mod:`snerl.cli`)."""
