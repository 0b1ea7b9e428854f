"""Submodules and buffers that the right-hand side reads at every evaluation, found on the module's class.

nn.Module keeps its submodules and buffers in dicts of its own (``_modules``, ``_buffers``), so a read such as
``self.plant`` first misses the instance and its class, raises an AttributeError that Python catches, and only then
calls ``nn.Module.__getattr__``. A WMR paper run makes 28 such reads an evaluation; measured side by side
(``benchmarks/attribute_reads.py``), they were about 7 % of its time. A :class:`Part` declared on the class is found
at once and reads the same dicts, so assigning, deleting, ``register_buffer``, ``.to()``, ``load_state_dict`` and
``torch.func.functional_call`` behave as for any nn.Module attribute::

    class ClosedLoop(nn.Module):
        plant = Part()   # then self.plant = plant in __init__, as usual
"""

from __future__ import annotations

from typing import Any


class Part:
    """A submodule or buffer of an nn.Module, read through the class (a non-data descriptor: a value the instance
    holds in its own ``__dict__``, such as a ``None`` assigned before any module, still comes first)."""

    __slots__ = ("name", "where")

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name
        self.where = "_modules"  # the dict the part was last found in: read first, one lookup where it is there

    def __get__(self, module: Any, owner: type | None = None) -> Any:
        if module is None:  # on the class: the descriptor itself
            return self
        try:
            return module.__dict__[self.where][self.name]
        except KeyError:
            return self._find(module)

    def _find(self, module: Any) -> Any:
        state = module.__dict__  # each dict absent before nn.Module.__init__
        for where in ("_modules", "_buffers", "_parameters"):  # nn.Module keeps a name in one of them at most
            found = state.get(where)
            if found is not None and self.name in found:
                self.where = where
                return found[self.name]
        raise AttributeError(f"'{type(module).__name__}' object has no attribute '{self.name}'")
