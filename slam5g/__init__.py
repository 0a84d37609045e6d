"""slam5g: 5G mmWave SLAM exploiting diffuse multipath — the application layer (CLI, files, plots)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("slam5g")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
