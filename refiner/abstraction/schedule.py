"""Learning-rate schedules of ``bench train-descriptors``: a pure function of the step, so a resumed training
continues the schedule exactly."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from refiner.training_defaults import DEFAULT_SCHEDULE, SCHEDULES


@dataclass(frozen=True)
class LRSchedule:
    """``cosine``: linear warm-up from 0 over ``warmup_steps``, then cosine from ``lr`` down to
    ``lr * final_fraction`` at ``steps``; ``constant``: ``lr`` at every step."""

    kind: str = DEFAULT_SCHEDULE
    lr: float = 1e-3
    steps: int = 1000
    warmup_steps: int = 200
    final_fraction: float = 0.02

    def __post_init__(self):
        if self.kind not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {self.kind!r}")

    def lr_at(self, step: int) -> float:
        """Learning rate of the optimiser step with 0-based index ``step``."""
        if self.kind == "constant":
            return self.lr
        if step < self.warmup_steps:
            return self.lr * (step + 1) / self.warmup_steps
        span = max(1, self.steps - self.warmup_steps)
        progress = min(1.0, (step - self.warmup_steps) / span)
        low = self.lr * self.final_fraction
        return low + (self.lr - low) * 0.5 * (1.0 + math.cos(math.pi * progress))

    def to_dict(self) -> dict:
        return asdict(self)
