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


def robot_view(root_tf=None, root_vel=None, joint_pos=None, joint_vel=None):
    """A :class:`~kresl_warp.kernels.state.RobotView` over the given Warp arrays (all on one device,
    leading dim num_envs); the ones left out are zeros."""
    import warp as wp

    from kresl_warp.kernels.state import RobotView, make_struct

    given = next(a for a in (root_tf, root_vel, joint_pos, joint_vel) if a is not None)
    n, d = given.shape[0], given.device
    return make_struct(
        RobotView,
        root_tf=root_tf if root_tf is not None else wp.zeros(n, dtype=wp.transform, device=d),
        root_vel=root_vel if root_vel is not None else wp.zeros(n, dtype=wp.spatial_vector, device=d),
        joint_pos=joint_pos if joint_pos is not None else wp.zeros((n, 12), dtype=float, device=d),
        joint_vel=joint_vel if joint_vel is not None else wp.zeros((n, 12), dtype=float, device=d),
    )
