"""The installed version of the project, for both programs' ``--version``."""

from importlib import metadata

DISTRIBUTION = "avalanche-search"


def version_text(program: str) -> str:
    """``PROGRAM VERSION`` (the installed distribution's; "unknown" when run from a tree
    that was never installed)."""
    try:
        number = metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        number = "unknown"
    return f"{program} {number}"
