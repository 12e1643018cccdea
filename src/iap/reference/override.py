"""Wrappers: what may replace a reference source's reference while a run goes.

A :class:`TargetOverride` (a ground station, :class:`iap.px4.gcs.GcsTargetSource`; a
controlled descent after a failure, :class:`iap.faults.reconfigure.Reconfiguration`)
sees the wrapped source's reference at each outer step and returns its own or that one.
:class:`Overridden` makes the pair a :class:`~iap.reference.base.ReferenceSource`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from iap.reference.base import Reference, ReferenceSource, extrapolate


class TargetOverride(Protocol):
    """Replaces (or keeps) the reference of the system's COM at each outer step."""

    def reference(self, t_s: float, ref: Reference) -> Reference:
        """The reference in force at t_s (s), given the wrapped source's ``ref`` (world
        NED, COM position in m, attitude world from body); ``ref`` itself to keep it."""


class Overridden:
    """``source``, replaced at each instant by what ``override`` says.

    The override is asked once per instant, in time order (``at`` for the same t_s again
    returns the same reference: a ground station's link is read once per step).
    While it replaces the reference, the preview extrapolates the replacement with its
    own rates (:func:`~iap.reference.base.extrapolate`); otherwise it is the source's.
    """

    is_constant = False

    def __init__(self, source: ReferenceSource, override: TargetOverride) -> None:
        self.source, self.override = source, override
        self._t_s: float | None = None
        self._ref: Reference | None = None
        self._replaced = False

    def at(self, t_s: float) -> Reference:
        ref = self._ref
        if t_s != self._t_s or ref is None:  # (ref is None only before the first call)
            own = self.source.at(t_s)
            ref = self._ref = self.override.reference(t_s, own)
            self._replaced = ref is not own
            self._t_s = t_s
        return ref

    def preview(self, t_s: float, ahead_s: Sequence[float]) -> list[Reference]:
        ref = self.at(t_s)
        if not self._replaced:
            return self.source.preview(t_s, ahead_s)
        return [extrapolate(ref, a) for a in ahead_s]
