"""The kernel: an MLP foot-target prior fitted on MPC data (SPEC "Kernel").

``model`` holds the network and its checkpoint format, ``dataset`` the dataset folder format,
split and subsampling, ``fit`` the training loop, seeds, Optuna search and data-size study.
"""

from kresl_warp.kernel.model import VARIANTS, KernelMLP, load_kernel, save_kernel

__all__ = ["VARIANTS", "KernelMLP", "load_kernel", "save_kernel"]
