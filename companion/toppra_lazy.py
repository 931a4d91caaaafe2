"""TOPPRA, without the second of start-up its plotting helpers cost.

``toppra.algorithm`` and ``toppra.parametrizer`` import ``matplotlib.pyplot`` at module level,
for plotting functions the companion never calls: a second of every start, more than the rest
of the flight's imports. While TOPPRA is imported, ``matplotlib.pyplot`` is a stand-in module
that imports the real one on first use of any of its names; it is taken out of
``sys.modules`` again at once, so that everyone else (the report's figure, after landing)
imports the real pyplot as usual.
"""

import importlib
import sys
import types
from typing import Any

_PYPLOT = "matplotlib.pyplot"


def _stand_in() -> types.ModuleType:
    stub = types.ModuleType(_PYPLOT, "pyplot, imported on first use (see companion.toppra_lazy)")

    def load(name: str) -> Any:
        return getattr(importlib.import_module(_PYPLOT), name)

    stub.__dict__["__getattr__"] = load  # PEP 562: called for any name the stub lacks
    return stub


_stub = None if _PYPLOT in sys.modules else _stand_in()
if _stub is not None:
    sys.modules[_PYPLOT] = _stub
try:
    import toppra
    import toppra.algorithm
    import toppra.constraint
finally:
    if _stub is not None and sys.modules.get(_PYPLOT) is _stub:
        del sys.modules[_PYPLOT]

__all__ = ["toppra"]
