"""CLI subcommands, one module each (see klane.cli)."""
