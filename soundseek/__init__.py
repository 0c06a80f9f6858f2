"""soundseek: sound-source localisation by switching-mode multi-robot teams, over Eclipse Zenoh.

Layers, imports pointing down only (``lint-imports`` checks the contract in pyproject.toml):
``app`` (commands) → ``runtime`` (engines, process loops, launcher) → the node packages
``world``, ``agent``, ``ground_station`` → ``model`` (the paper) → ``core`` (parameters, wire
contract, bus, guard, faults).
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version

try:
    __version__ = _version("soundseek")
except PackageNotFoundError:  # a checkout that was never installed
    __version__ = "0+unknown"
