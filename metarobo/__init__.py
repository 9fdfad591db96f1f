"""metarobo: differentiable dynamics, design optimisation and robots from path-generating
mechanical metamaterials."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("metarobo")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"
