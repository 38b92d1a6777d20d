"""Subcommands of ``qdelay-sitl`` (one module each, discovered by ``qdelay_sitl.cli``)."""
