"""The law interface of the arm laws: what a law measures (`Obs`) and what it answers (`ArmLaw`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class Obs:
    """What a law measures at one control instant."""
    i: int                 # sample index within the trial
    t: float               # s since the trial started
    q: np.ndarray          # rad
    v: np.ndarray          # rad/s
    x: np.ndarray          # end-effector position (task space), m
    x_dot: np.ndarray      # m/s
    f: np.ndarray          # measured interaction force: joint torque tau_e (ch. 2, 3, 4) or task force f (ch. 5, 6)


class ArmLaw(Protocol):
    name: str

    def start_trial(self, k: int, n_steps: int, dt: float) -> None: ...
    def step(self, obs: Obs) -> np.ndarray: ...
    def end_trial(self) -> None: ...
