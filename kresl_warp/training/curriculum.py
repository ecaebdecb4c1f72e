"""The push curriculum of ``kresl train`` (:class:`~kresl_warp.training.config.PushCurriculumConfig`):
the training pushes' top magnitude rises from the SPEC's 350 N towards the sweep's 900 N as the
agent learns to stand them.

A fixed U[100, 900] N from the first iteration ends most episodes in falls (a CPU fine-tune of the
shipped agent: 95 % of its episodes, docs/deviations.md), so the agent sees few episodes that teach
it anything; the curriculum keeps the falls per push between ``raise_below`` and ``lower_above``
while the range widens. The signal is falls per push, not per ended episode: a fall ends its
episode early and an episode without one runs its full 60 s, so among the episodes that end in an
iteration the falls are over-represented (a CPU fine-tune: 70-90 % of the ended episodes were
falls while one push in ten felled the robot).
"""

from __future__ import annotations

from kresl_warp.errors import BadInput


def check_thresholds(cfg) -> None:
    """Refuse a ``PushCurriculumConfig`` whose raise threshold is not below its lower threshold."""
    if cfg.raise_below >= cfg.lower_above:
        raise BadInput(f"train.push_curriculum.raise_below ({cfg.raise_below}) must be below "
                       f"lower_above ({cfg.lower_above})")


class PushCurriculum:
    """The top push magnitude, and the pushes and falls counted since the last decision.

    Args:
        cfg: the curriculum's settings (``PushCurriculumConfig``).
        final: the largest top magnitude [N] (``env.push.force[1]``).
        floor: the pushes' lower bound [N] (``env.push.force[0]``); the top never goes below it.
    """

    def __init__(self, cfg, final: float, floor: float = 0.0):
        check_thresholds(cfg)
        self.cfg = cfg
        self.final = float(final)
        self.bottom = max(float(floor), min(float(cfg.start), self.final))
        """The lowest top magnitude: ``start`` (clamped into [floor, final])."""
        self.level = self.bottom
        """The current top magnitude [N]."""
        self.pushes = 0.0
        self.falls = 0.0

    def update(self, pushes: float, falls: float) -> bool:
        """Count one iteration's ``pushes`` and ``falls``; once ``min_pushes`` pushes have come,
        move the level by one step if the falls per push ask for it and start counting again.
        Returns whether the level changed."""
        self.pushes += float(pushes)
        self.falls += float(falls)
        if self.pushes < self.cfg.min_pushes:
            return False
        rate = self.falls / self.pushes
        self.pushes = self.falls = 0.0
        old = self.level
        if rate < self.cfg.raise_below:
            self.level = min(self.level + self.cfg.step, self.final)
        elif rate > self.cfg.lower_above:
            self.level = max(self.level - self.cfg.step, self.bottom)
        return self.level != old

    def state_dict(self) -> dict:
        return {"level": self.level, "pushes": self.pushes, "falls": self.falls}

    def load_state_dict(self, state: dict) -> None:
        self.level = min(max(float(state.get("level", self.level)), self.bottom), self.final)
        self.pushes = float(state.get("pushes", 0.0))
        self.falls = float(state.get("falls", 0.0))
