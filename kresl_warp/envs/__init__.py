"""The residual-learning environment (SPEC "Residual agent"): rsl-rl-lib's ``VecEnv`` over the
batched world, the frozen kernel as its foot-target prior.

``ResidualEnv(ResidualEnvConfig(...), prior)`` builds it; :func:`load_prior` reads a kernel file;
:class:`NominalPrior` stands in for a fitted kernel in tests and smoke runs.
"""

from kresl_warp.envs.config import FallConfig, ResidualEnvConfig, RewardConfig
from kresl_warp.envs.observation import OBS_DIM, OBS_TERMS, obs_slices
from kresl_warp.envs.prior import NominalPrior, check_prior, load_prior

__all__ = [
    "OBS_DIM",
    "OBS_TERMS",
    "FallConfig",
    "NominalPrior",
    "ResidualEnv",
    "ResidualEnvConfig",
    "RewardConfig",
    "check_prior",
    "load_prior",
    "obs_slices",
]


def __getattr__(name: str):
    # ResidualEnv pulls in the simulator (Newton); import it only when asked for.
    if name == "ResidualEnv":
        from kresl_warp.envs.residual import ResidualEnv

        return ResidualEnv
    raise AttributeError(name)
