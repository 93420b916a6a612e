"""Scripted chunk streams for the execution-policy tests (test_execution, test_act).

Chunk q (queries numbered in order) holds the value ``(100 q + i) / 1e4`` at position i in action
dimension 0, so every executed action names the chunk and position it came from.
"""

import numpy as np

from wam.core.policy_interface import Observation

H = None  # a hold in the expected sequences


def value(q: int, i: int) -> float:
    return (100 * q + i) / 1e4


class Scripted:
    """Chunks of length ``horizon``; declares it unless ``declare=False``."""

    def __init__(self, horizon: int, declare: bool = True):
        self._h = horizon
        if declare:
            self.horizon = horizon
        self.n = 0

    def reset(self, task):
        self.n = 0

    def infer(self, obs):
        c = np.zeros((self._h, 7), dtype=np.float32)
        c[:, 0] = [value(self.n, i) for i in range(self._h)]
        c[:, 6] = 1.0 if self.n % 2 else -1.0
        self.n += 1
        return c


def obs_at(t: int) -> Observation:
    return Observation(images={}, state=np.zeros(8, np.float32), task="t", step=t)
