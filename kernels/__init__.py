"""Warp kernels of the paper's analytical boxes: PD, gait generator, IK/FK, command generator and
its target sampler, low-pass filter, the kernel MLP's layers, pushes and rewards. Each module is one
box; math lives in ``@wp.func`` helpers. :mod:`kresl_warp.pipeline` launches them in Fig. 1's order."""
