"""torchdiffeq without its SciPy import: ``odeint`` and the methods' table, as ``torchdiffeq`` has them.

torchdiffeq's ``odeint`` module imports its ``scipy_solver`` method's wrapper, and with it ``scipy.integrate``
(about 0.3 s, a sixth of a short run's imports), for a method no run of this project uses unless it names it. Here
that wrapper is stood in for while torchdiffeq imports, by a class that imports the real one when ``scipy_solver``
is first used; every other method, and ``odeint`` itself, are torchdiffeq's own. Where torchdiffeq was imported
already (or imports differently), it is used as it is.
"""

from __future__ import annotations

import sys
import types
from typing import Any

_WRAPPER = "torchdiffeq._impl.scipy_wrapper"


def _wrapper() -> type:
    from torchdiffeq._impl.scipy_wrapper import ScipyWrapperODESolver  # noqa: PLC0415 - the point of it all

    return ScipyWrapperODESolver


class _Deferred(type):
    def __getattr__(cls, name: str) -> Any:  # valid_callbacks and the like: the real class's
        return getattr(_wrapper(), name)


class ScipySolver(metaclass=_Deferred):
    """torchdiffeq's ``scipy_solver`` method, its SciPy import paid by the run that uses it: an instance is the
    real wrapper's, and the class's attributes are the real class's."""

    def __new__(cls, *args: Any, **kwargs: Any) -> Any:
        return _wrapper()(*args, **kwargs)


def _import() -> None:
    if "torchdiffeq._impl.odeint" in sys.modules or _WRAPPER in sys.modules:
        return
    stand_in = types.ModuleType(_WRAPPER)
    stand_in.ScipyWrapperODESolver = ScipySolver
    sys.modules[_WRAPPER] = stand_in
    try:
        import torchdiffeq  # noqa: F401, PLC0415
    finally:
        if sys.modules.get(_WRAPPER) is stand_in:  # a later import of the wrapper gets the real one
            del sys.modules[_WRAPPER]


_import()

from torchdiffeq import odeint  # noqa: E402
from torchdiffeq._impl.odeint import SOLVERS  # noqa: E402

__all__ = ["odeint", "SOLVERS", "ScipySolver"]
