"""Warp kernels of the paper's analytical boxes: PD, gait generator, IK/FK, command generator,
low-pass filter, pushes and rewards. Each module is one box; math lives in ``@wp.func`` helpers."""
