"""The curriculum by step count (training.curriculum; see training.common)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from satavoid.config import CurriculumStage
from satavoid.scenario.generator import Stage


# --------------------------------------------------------------------------- curriculum
@dataclass(frozen=True)
class Phase:
    index: int
    name: str
    start: int
    end: int | None  # None: on to the end of training
    stage: Stage | None  # None: the scenario's own values (no curriculum)


class Curriculum:
    """training.curriculum as a schedule by step count (see the module docstring)."""

    def __init__(self, stages: Sequence[CurriculumStage], default_name: str = "train"):
        phases: list[Phase] = []
        start = 0
        for i, st in enumerate(stages):
            last = i == len(stages) - 1
            phases.append(Phase(
                index=i, name=st.name, start=start, end=None if last else start + st.steps,
                stage=Stage(name=st.name, collision_probability=st.collision_probability,
                            debris_radius_m=st.debris_radius_m, ttc_steps=st.ttc_steps),
            ))
            start += st.steps
        if not phases:
            phases.append(Phase(index=0, name=default_name, start=0, end=None, stage=None))
        self.phases = tuple(phases)

    def index_at(self, timesteps: int) -> int:
        for ph in reversed(self.phases):
            if timesteps >= ph.start:
                return ph.index
        return 0

    def phase_at(self, timesteps: int) -> Phase:
        return self.phases[self.index_at(timesteps)]
