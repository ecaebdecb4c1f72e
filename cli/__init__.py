"""The ``kresl`` command line (Typer)."""
