"""Named slices of a flat parameter vector (what a generated solver takes as ``p``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from iap.model.types import FloatArray


@dataclass
class ParamLayout:
    """Ordered named blocks; ``pack`` builds the vector, ``sym`` the CasADi symbols."""

    blocks: list[tuple[str, int]] = field(default_factory=list)

    def add(self, name: str, size: int) -> ParamLayout:
        self.blocks.append((name, size))
        return self

    @property
    def size(self) -> int:
        return sum(s for _, s in self.blocks)

    def slices(self) -> dict[str, slice]:
        out, i = {}, 0
        for name, s in self.blocks:
            out[name] = slice(i, i + s)
            i += s
        return out

    def split(self, p: Any) -> dict[str, Any]:
        """Split a flat vector or CasADi symbol into its named blocks."""
        return {name: p[sl] for name, sl in self.slices().items()}

    def template(self, **fixed: npt.ArrayLike) -> ParamTemplate:
        """A packer with the ``fixed`` blocks filled once (see :class:`ParamTemplate`)."""
        return ParamTemplate(self, fixed)

    def pack(self, **values: npt.ArrayLike) -> FloatArray:
        """The flat vector from named values (each flattened row-major); all required."""
        out = np.empty(self.size)
        sl = self.slices()
        missing = set(sl) - set(values)
        if missing:
            raise KeyError(f"parameter blocks missing: {sorted(missing)}")
        for name, s in sl.items():
            v = np.ravel(np.asarray(values[name], dtype=float))
            if v.size != s.stop - s.start:
                raise ValueError(f"parameter block {name!r}: expected {s.stop - s.start} values")
            out[s] = v
        return out


class ParamTemplate:
    """The blocks that never change packed once; ``pack`` fills the others into a
    copy (what the controller calls per stage and step: the same vector as
    ``ParamLayout.pack`` with all blocks, for a fraction of the time)."""

    def __init__(self, layout: ParamLayout, fixed: Mapping[str, npt.ArrayLike]):
        self._slices = layout.slices()
        unknown = set(fixed) - set(self._slices)
        if unknown:
            raise KeyError(f"parameter blocks unknown: {sorted(unknown)}")
        self.free = [name for name in self._slices if name not in fixed]
        self._free_set = frozenset(self.free)
        self._base = layout.pack(**fixed, **{n: np.zeros(self._size(n)) for n in self.free})

    def _size(self, name: str) -> int:
        s = self._slices[name]
        return int(s.stop - s.start)

    def pack(self, **values: npt.ArrayLike) -> FloatArray:
        """Every block not fixed, by name (flattened row-major); all required."""
        if values.keys() != self._free_set:
            raise KeyError(f"expected the parameter blocks {self.free}, got {sorted(values)}")
        out = self._base.copy()
        for name, v in values.items():
            out[self._slices[name]] = np.ravel(v)
        return out

    def pack_stages(self, n_stages: int, **values: npt.ArrayLike) -> FloatArray:
        """``pack`` for ``n_stages`` stages at once: (n_stages, np), row i = stage i.
        Each value is one block for every stage (its size) or one per stage
        (n_stages, size; a stage's block flattened row-major)."""
        if values.keys() != self._free_set:
            raise KeyError(f"expected the parameter blocks {self.free}, got {sorted(values)}")
        out = np.empty((n_stages, self._base.size))
        out[:] = self._base  # np.tile's copy, without its reshaping overhead
        for name, v in values.items():
            a = np.asarray(v, dtype=float)
            size = self._size(name)
            out[:, self._slices[name]] = a.reshape(-1, size) if a.size != size else a.ravel()
        return out
