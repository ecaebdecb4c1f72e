"""Errors shared by the core and the CLI (the core never imports ``kresl_warp.cli``)."""


class BadInput(ValueError):
    """Raised for bad user input anywhere in kresl; the CLI prints one line and exits 2."""
