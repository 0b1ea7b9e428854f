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

    __slots__ = ("name",)

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, module: Any, owner: type | None = None) -> Any:
        if module is None:  # on the class: the descriptor itself
            return self
        state, name = module.__dict__, self.name  # each dict absent before nn.Module.__init__
        modules = state.get("_modules")
        if modules is not None and name in modules:
            return modules[name]
        buffers = state.get("_buffers")
        if buffers is not None and name in buffers:
            return buffers[name]
        parameters = state.get("_parameters")
        if parameters is not None and name in parameters:
            return parameters[name]
        raise AttributeError(f"'{type(module).__name__}' object has no attribute '{name}'")
