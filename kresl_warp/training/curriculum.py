"""The push curriculum of ``kresl train`` (:class:`~kresl_warp.training.config.PushCurriculumConfig`):
the training pushes' top magnitude rises from the SPEC's 350 N towards the sweep's 900 N as the
agent learns to stand them.

A fixed U[100, 900] N from the first iteration ends most episodes in falls (a CPU fine-tune of the
shipped agent: 95 % of its episodes, docs/deviations.md), so the agent sees few episodes that teach
it anything; the curriculum keeps the fall rate near ``raise_below`` while the range widens.
"""

from __future__ import annotations

from kresl_warp.errors import BadInput


class PushCurriculum:
    """The top push magnitude and the episode counts since it last moved.

    Args:
        cfg: the curriculum's settings (``PushCurriculumConfig``).
        final: the largest top magnitude [N] (``env.push.force[1]``).
        floor: the pushes' lower bound [N] (``env.push.force[0]``); the top never goes below it.
    """

    def __init__(self, cfg, final: float, floor: float = 0.0):
        if cfg.raise_below >= cfg.lower_above:
            raise BadInput(f"train.push_curriculum.raise_below ({cfg.raise_below}) must be below "
                           f"lower_above ({cfg.lower_above})")
        self.cfg = cfg
        self.final = float(final)
        self.bottom = max(float(floor), min(float(cfg.start), self.final))
        """The lowest top magnitude: ``start`` (clamped into [floor, final])."""
        self.level = self.bottom
        """The current top magnitude [N]."""
        self.episodes = 0.0
        self.falls = 0.0

    def update(self, episodes: float, falls: float) -> bool:
        """Count one iteration's ended ``episodes`` and their ``falls``; once ``min_episodes`` have
        ended, move the level by one step if their fall rate asks for it and start counting again.
        Returns whether the level changed."""
        self.episodes += float(episodes)
        self.falls += float(falls)
        if self.episodes < self.cfg.min_episodes:
            return False
        rate = self.falls / self.episodes
        self.episodes = self.falls = 0.0
        old = self.level
        if rate < self.cfg.raise_below:
            self.level = min(self.level + self.cfg.step, self.final)
        elif rate > self.cfg.lower_above:
            self.level = max(self.level - self.cfg.step, self.bottom)
        return self.level != old

    def state_dict(self) -> dict:
        return {"level": self.level, "episodes": self.episodes, "falls": self.falls}

    def load_state_dict(self, state: dict) -> None:
        self.level = min(max(float(state.get("level", self.level)), self.bottom), self.final)
        self.episodes = float(state.get("episodes", 0.0))
        self.falls = float(state.get("falls", 0.0))
