"""Assertions shared by the CLI tests (imported as ``helpers``: pytest puts ``tests/`` on the path)."""


def one_line_error(result, *needles: str) -> str:
    """A Typer ``CliRunner`` result of refused input: exit code 2, exactly one output line, an
    ``error:`` line holding every one of ``needles``, and no traceback. Returns that line."""
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert "Traceback" not in result.output
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]
