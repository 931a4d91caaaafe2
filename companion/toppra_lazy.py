"""TOPPRA, without the second of start-up its plotting helpers cost.

``toppra.algorithm`` and ``toppra.parametrizer`` import ``matplotlib.pyplot`` at module level,
for plotting functions the companion never calls: a second of every start, more than the rest
of the flight's imports. While TOPPRA is imported, ``matplotlib.pyplot`` (and ``matplotlib``,
whose own import is a quarter of a second more) are stand-in modules that import the real one
on first use of any of their names; they are taken out of ``sys.modules`` again at once, so
that everyone else (the report's figure, after landing) imports the real ones as usual.
"""

import importlib
import sys
import types
from typing import Any

_PACKAGE, _PYPLOT = "matplotlib", "matplotlib.pyplot"


def _stand_in(name: str, **names: Any) -> types.ModuleType:
    """A module that imports the real ``name`` on first use of any name it does not hold."""
    stub = types.ModuleType(name, f"{name}, imported on first use (see companion.toppra_lazy)")
    stub.__dict__.update(names)

    def load(attr: str) -> Any:
        return getattr(importlib.import_module(name), attr)

    stub.__dict__["__getattr__"] = load  # PEP 562: called for any name the stub lacks
    return stub


# ``import matplotlib.pyplot as plt`` imports the package itself first (a quarter of a second
# more) unless it is in sys.modules too: its stand-in holds pyplot's.
_stubs: dict[str, types.ModuleType] = {}
if _PYPLOT not in sys.modules:
    _stubs[_PYPLOT] = _stand_in(_PYPLOT)
    if _PACKAGE not in sys.modules:
        _stubs[_PACKAGE] = _stand_in(_PACKAGE, pyplot=_stubs[_PYPLOT])
sys.modules.update(_stubs)
try:
    import toppra
    import toppra.algorithm
    import toppra.constraint
finally:
    for _name, _stub in _stubs.items():
        if sys.modules.get(_name) is _stub:
            del sys.modules[_name]

__all__ = ["toppra"]
