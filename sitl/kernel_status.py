"""Whether the compiled loops (``sitl/_kernel.c``) can be used, and the extension if they can.

``python -m sitl.kernel_status`` is the install's check (the Makefile runs it): where a C
compiler is at hand, the extension must have been built from the source beside it; where
there is none, the vehicle runs the Python (3-4x slower, the same results) and this says so.
"""

import importlib
import importlib.util
import math
import pathlib
import shlex
import shutil
import sys
import sysconfig
from types import ModuleType

SOURCE = pathlib.Path(__file__).with_name("_kernel.c")
CHECKOUT = (pathlib.Path(__file__).parents[1] / "setup.py").is_file()
"""Running from the source tree (an editable install), where the build sits beside its source.
An installed wheel's files are written in whatever order its installer chose: their times say
nothing about which was built from which."""


def built() -> pathlib.Path | None:
    """The extension that ``import sitl._kernel`` would load, if there is one."""
    spec = importlib.util.find_spec("sitl._kernel")
    return pathlib.Path(spec.origin) if spec is not None and spec.origin else None


def stale(source: pathlib.Path, build: pathlib.Path) -> bool:
    """Whether ``build`` was compiled before ``source`` last changed (both must exist)."""
    return source.is_file() and build.is_file() and source.stat().st_mtime > build.stat().st_mtime


def stale_build() -> str | None:
    """What to tell a user whose build is older than the source beside it (None: it is not)."""
    build = built()
    if build is not None and CHECKOUT and stale(SOURCE, build):
        return (
            f"sitl/_kernel.c is newer than its build {build.name}: the vehicle runs its "
            "Python loops (3-4x slower) until make rebuilds it"
        )
    return None


FUNCTIONS = (
    "hypot",
    "run",
    "shape_reference",
    "shape_to_input",
    "position_control",
    "thrust_vector_to_attitude",
)
"""What the vehicle takes from the extension: the 400 Hz loop, and the outer loop's laws."""


def load() -> tuple[ModuleType | None, str | None]:
    """The extension, or None and why it is not to be used: not built, built from an older
    ``_kernel.c`` than the one beside it (a checkout since, which might no longer be the
    Python's twin), or not loadable."""
    if built() is None:
        return None, "sitl._kernel is not built"
    why = stale_build()
    if why is not None:
        return None, why
    try:
        module = importlib.import_module("sitl._kernel")
    except ImportError as e:
        return None, f"sitl._kernel does not load: {e}"
    missing = [name for name in FUNCTIONS if not hasattr(module, name)]
    if missing:
        return None, f"sitl._kernel lacks {', '.join(missing)}: make rebuilds it"
    if not _same_hypot(module):
        version = ".".join(map(str, sys.version_info[:2]))
        return None, (
            f"{OTHER_HYPOT} and this Python {version} rounds math.hypot otherwise: the vehicle "
            "runs its Python loops"
        )
    return module, None


OTHER_HYPOT = "sitl._kernel's hypot is CPython 3.11's,"
"""How :func:`load` begins its reason when this Python's math.hypot is another: no rebuild
helps, and the Python loops give this Python's results (3-4x slower)."""


HYPOT_PROBES = (
    (3.0, 4.0),
    (1e-3, 7.5),
    (0.1, 0.2),
    (123456.789, 0.000123),
    (1e300, 3e299),
    (2.2250738585072014e-308, 1.5e-308),
    (1.1e-310, 7.7e-311),
    (5e-324, 5e-324),
    (float.fromhex("0x0.374c1fc15457ep-1022"), float.fromhex("0x0.2e1a7c26fac76p-1022")),
)
"""Pairs whose math.hypot the extension must round as this Python does (normal, huge and
subnormal magnitudes; the last, two subnormals, is one that CPython 3.12's algorithm rounds
otherwise): its outer loop's norms are the Python's only if its hypot is."""


def _same_hypot(module: ModuleType) -> bool:
    return all(module.hypot(a, b) == math.hypot(a, b) for a, b in HYPOT_PROBES)


def problem() -> str | None:
    """Why the extension is not to be used (None: it is)."""
    return load()[1]


def compiler() -> str | None:
    """The C compiler this Python builds extensions with, if it is installed and this Python's
    headers are there to build against (a system Python without its -dev package has none)."""
    cc = shlex.split(sysconfig.get_config_var("CC") or "cc")
    found = shutil.which(cc[0]) if cc else None
    headers = pathlib.Path(sysconfig.get_paths()["include"], "Python.h")
    return found if found is not None and headers.is_file() else None


def main() -> int:
    why = problem()
    if why is None:
        return 0
    cc = compiler()
    if why.startswith(OTHER_HYPOT):
        print(f"note: {why}, 3-4x slower")
        return 0
    if cc is None:
        print(
            f"note: {why} (no C compiler, or no Python headers): the vehicle runs its loops "
            "in Python, 3-4x slower"
        )
        return 0
    if built() is None:
        why = f"{why}, though {cc} is here: the build failed"
    print(
        f"error: {why}; rebuild, and see why it fails if it does, with "
        f"{sys.executable} setup.py build_ext --inplace",
        file=sys.stderr,
    )
    return 1


if __name__ == "__main__":
    sys.exit(main())
