"""The law interface, defined once, at the two levels of the thesis's framework (Fig. 6.1):

* an **outer law** (`OuterLaw`: the wrist laws of control/laws.py, and the task axes of control/arm.py's
  position-based arm) turns one measured interaction force into a position demand for an inner loop:
  `step(Observation, dt) -> Output`. On Nancy's wrist the drive's own position loop is that inner loop;
* an **arm law** (`ArmLaw`: control/learning.py, control/impedance_learning.py, control/arm.py) commands the
  joint torques of an n-joint arm trial after trial: `start_trial`, `step(Obs) -> tau`, `end_trial`, its learned
  state kept across trials (reset or aligned by the runner, Remark 11).

Both are transport-free: the services (services/controller.py, services/arm_controller.py) and the fast path
(experiments/fastpath.py) feed them. As Pinocchio keeps a constant Model apart from its mutable Data, a law's
attributes are its parameters (the thesis's values as defaults; a tuning sets them before a run, nothing changes
them during one) and everything it learns, integrates or filters while it runs is in `law.data`, a small dataclass
per law (`new_data()` makes a fresh one and `reset()` installs it; `copy.deepcopy(law.data)` snapshots a learned
state and `reset(snapshot)` puts it back). The outer laws are frozen dataclasses.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class Observation:
    """What an outer law measures: one axis at one instant."""
    t: float       # s
    x: float       # rad (the wrist) or m (a task axis)
    x_dot: float   # rad/s or m/s
    f: float       # N m or N, robot on human (thesis sign, core/conventions.py)


@dataclass
class Output:
    """What an outer law answers."""
    x_d: float                  # position demand for the inner loop, rad or m
    x_0: float                  # rest position of the impedance model
    impedance_error: float      # x_d - x: inner-loop tracking error e_1 of (6.30)
    params: dict = field(default_factory=dict)   # the law's internal signals, logged with the command


class OuterLaw(Protocol):
    name: str

    def reset(self, data=None) -> None: ...
    def restart(self, x: float) -> None: ...   # start again with the wrist at x: the next x_d is x (no jump)
    def step(self, obs: Observation, dt: float) -> Output: ...


@dataclass
class Obs:
    """What an arm law measures at one control instant."""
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
