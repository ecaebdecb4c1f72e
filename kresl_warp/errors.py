"""Errors shared by the core and the CLI (the core never imports ``kresl_warp.cli``)."""

BAD_INPUT_EXIT = 2
"""Exit code of a command refused for bad input (after one line on stderr saying why)."""

INTERRUPTED_EXIT = 130
"""Exit code of a command stopped by Ctrl-C (128 + SIGINT), after one ``interrupted:`` line."""


class BadInput(ValueError):
    """Raised for bad user input anywhere in kresl; the CLI prints one line and exits
    :data:`BAD_INPUT_EXIT`."""
