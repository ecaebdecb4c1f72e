"""kresl: quadruped locomotion by kernel-based residual learning on NVIDIA Warp and Newton.

Subpackages ``kresl_warp.kernels`` (Warp kernels), ``kresl_warp.terrains`` (trimesh terrain
builders) and ``kresl_warp.cli`` (the Typer app) live at the repository root and are linked in.
"""

__version__ = "0.1.0"
