"""Subcommands of the ``shprobe`` CLI, one module each (see :mod:`shprobe.cli`)."""
