"""What may replace the scenario's target while a run goes (a ground station).

The loop asks it at every outer step, after the scenario's reference and before a
controlled descent (which has the last word). :class:`iap.px4.gcs.GcsTargetSource`
is one: a ground station's position / attitude targets and sticks.
"""

from __future__ import annotations

from typing import Protocol

from iap.control.base import Reference


class TargetOverride(Protocol):
    """Replaces (or keeps) the reference of the system's COM at each outer step."""

    def reference(self, t_s: float, ref: Reference) -> Reference:
        """The reference in force at t_s (s), given the scenario's ``ref`` (world NED,
        COM position in m, attitude world from body); ``ref`` itself to keep it."""
