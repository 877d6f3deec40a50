"""The twin: the shared loop, the experiments, the lockstep observer, logs, viewer, studies."""

from importlib.metadata import PackageNotFoundError, version


def package_version() -> str:
    """The installed version of the project (``unknown`` when run from a bare checkout)."""
    try:
        return version("flexible-four-bar-twin")
    except PackageNotFoundError:
        return "unknown"
