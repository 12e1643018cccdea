"""The scenario's motor faults, injected where the plant takes its thrust targets.

Plant side only: the simulation loop hands the thrust targets it gives the plant to
:meth:`MotorFaultInjection.thrust_targets`, which replaces those of a failed motor
(bypassing the saturation: a lost motor goes to 0 N even when thrust_min_n > 0). The
plant's first-order motor lag still acts, so a lost thrust spins down with the motor
time constant and a stuck one stays where it was.
"""

from __future__ import annotations

import numpy as np


class MotorFaultInjection:
    """``faults``: the scenario's [[fault]] list (iap.scenario.schema.MotorFault)."""

    def __init__(self, faults, n: int):
        self.faults = list(faults)
        self.n = n
        self._stuck_n: dict[int, float] = {}  # sub-UAV index -> thrust it is stuck at

    def active(self, t_s: float) -> list:
        return [f for f in self.faults if t_s >= f.at_s - 1e-12]

    def steady_between(self, t0_s: float, t1_s: float) -> bool:
        """True when no fault starts in (t0_s, t1_s]: :meth:`thrust_override` and
        :meth:`torque_lost` at t0_s hold until t1_s (a stuck thrust is the one taken at
        the fault's first instant, t0_s at the latest)."""
        return len(self.active(t0_s)) == len(self.active(t1_s))

    def thrust_override(self, t_s: float, thrust_now_n: np.ndarray) -> np.ndarray | None:
        """(n,) thrust targets of the failed motors, NaN for healthy ones; None if none
        has failed yet. ``thrust_now_n``: the plant's thrust now (a stuck motor without
        ``stuck_thrust_n`` keeps the value it has when it sticks)."""
        act = self.active(t_s)
        if not act:
            return None
        out = np.full(self.n, np.nan)
        for f in act:
            i = f.sub_uav - 1
            if f.kind == "thrust_lost":
                out[i] = 0.0
            else:
                if i not in self._stuck_n:
                    stuck = f.stuck_thrust_n
                    self._stuck_n[i] = float(thrust_now_n[i]) if stuck is None else stuck
                out[i] = self._stuck_n[i]
        return out

    def torque_lost(self, t_s: float) -> np.ndarray:
        """(n,) bool: sub-UAVs whose attitude torque is gone too."""
        out = np.zeros(self.n, dtype=bool)
        for f in self.active(t_s):
            out[f.sub_uav - 1] = f.attitude_torque_lost
        return out
