"""Reading YAML configuration files into checked values, with one-line errors.

Both the search configuration and the world file are YAML read once at the edge: these
helpers load a file (refusing a key given twice, which PyYAML would silently keep the last
of) and check its values, raising :class:`~avalanche.errors.ConfigError` that names the
dotted field (``area.corners_ne_m[2]``) and the reason.
"""

import contextlib
import math
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from avalanche.errors import ConfigError


class _UniqueKeyLoader(yaml.SafeLoader):
    """A safe loader that refuses a key given twice, and aliases.

    A configuration needs no ``&anchor``/``*alias``; nested aliases ("billion laughs") expand
    to a value exponentially larger than the file, whose error message alone never finished.
    """

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, "aliases (*name) are not allowed here", event.start_mark
            )
        return super().compose_node(parent, index)


def _construct_unique_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    seen: set[object] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"found the key {key!r} twice", key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node)


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping
)


MAX_FILE_BYTES = 100_000
"""A config file is a few kB: one larger than this (or a device that never ends) is not one,
and parsing megabytes of YAML would take minutes."""


def _read(path: pathlib.Path) -> str:
    try:
        with path.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(str(path), "no such file") from None
    except IsADirectoryError:
        raise ConfigError(str(path), "a directory, not a file") from None
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read it: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(str(path), f"larger than {MAX_FILE_BYTES // 1000} kB: not a config file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), f"cannot read it: not UTF-8 text ({exc.reason})") from None


def load_yaml(path: pathlib.Path) -> object:
    """The parsed content of a YAML file; a missing, unreadable, oversized or malformed file
    is an error."""
    text = _read(path)
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except RecursionError:
        raise ConfigError(str(path), "not valid YAML: nested too deeply") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(str(path), f"not valid YAML: {problem}{where}") from None


def join(section: str, key: str) -> str:
    """The dotted name of ``key`` inside ``section`` (the top level has no name)."""
    return f"{section}.{key}" if section else key


def mapping(
    value: object,
    name: str,
    allowed: Sequence[str],
    required: Sequence[str] = (),
    *,
    null_is_empty: bool = False,
) -> Mapping[str, object]:
    """A mapping whose keys are all ``allowed`` and include every ``required`` one.

    With ``null_is_empty`` a section whose keys are all commented out (YAML reads it as null)
    counts as empty: the defaults.
    """
    if value is None and null_is_empty:
        value = {}
    if not isinstance(value, Mapping):
        raise ConfigError(name, f"expected a mapping of {', '.join(allowed)}, got {value!r}")
    for key in value:
        if not isinstance(key, str) or key not in allowed:
            raise ConfigError(
                join(name, str(key)), f"unknown key (expected one of: {', '.join(allowed)})"
            )
    for key in required:
        if key not in value:
            raise ConfigError(join(name, key), "missing")
    return value


MAX_MAGNITUDE = 1e9
"""No field of any config means anything beyond this: a larger number is a typing error (and
would make the messages about it unreadable)."""
SHOWN_CHARS = 60


def shown(value: object) -> str:
    """``repr(value)``, cut short: an error message never renders a huge value."""
    text = repr(value)
    return text if len(text) <= SHOWN_CHARS else text[: SHOWN_CHARS - 3] + "..."


def number(
    value: object, name: str, *, minimum: float | None = None, allow_inf: bool = False
) -> float:
    """A finite number (booleans and numeric-looking text refused, with a hint for the latter)
    of at most :data:`MAX_MAGNITUDE`."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        hint = ""
        if isinstance(value, str):
            with contextlib.suppress(ValueError):
                float(value)
                hint = " (YAML reads 1e-3 as text: write 1.0e-3)"
        raise ConfigError(name, f"expected a number, got {shown(value)}{hint}")
    try:
        out = float(value)
    except OverflowError:  # an integer of hundreds of digits
        raise ConfigError(name, f"{shown(value)} is too large") from None
    if math.isnan(out) or (math.isinf(out) and not allow_inf):
        raise ConfigError(name, f"expected a finite number, got {shown(value)}")
    if math.isfinite(out) and abs(out) > MAX_MAGNITUDE:
        raise ConfigError(name, f"{out:.3g} is too large (more than {MAX_MAGNITUDE:.0e})")
    if minimum is not None and out < minimum:
        raise ConfigError(name, f"must be >= {minimum}, got {shown(value)}")
    return out


def at_most(value: float, high: float, name: str, unit: str) -> None:
    """Refuse ``value`` above ``high`` (a bound of the field, in ``unit``)."""
    if value > high:
        raise ConfigError(name, f"{value:g} {unit} is more than the {high:g} {unit} allowed")


def numbers(value: object, name: str, what: str, count: int | None = None) -> tuple[float, ...]:
    """A list of finite numbers (``count`` of them when given), described as ``what``."""
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ConfigError(name, f"expected {what}, got {value!r}")
    if count is not None and len(value) != count:
        raise ConfigError(name, f"expected {what}, got {value!r}")
    return tuple(number(v, f"{name}[{i}]") for i, v in enumerate(value))
