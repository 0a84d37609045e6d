"""slam5g: 5G mmWave SLAM exploiting diffuse multipath.

One import root: the repository's folders ``model/``, ``frontend/``, ``factors/`` and
``backend/`` are installed as ``slam5g.model``, ``slam5g.frontend``, ``slam5g.factors`` and
``slam5g.backend`` (docs/conventions.md §1).
"""

from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

try:
    __version__ = version("slam5g")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"


def _source_tree_path() -> list[str]:
    """The repository root, when this package is the source folder ``slam5g/`` of a checkout.

    A Python started in the repository root (pytest, a REPL, ``python -m``) imports this folder
    before any installed copy, and the folder lacks the mapped sub-packages: they are its
    siblings.  Searching the root too finds them there, the same files an editable install maps.
    An installed copy has its sub-packages inside it and searches nothing else.
    """
    here = Path(__file__).resolve().parent
    root = here.parent
    if (here / "model").is_dir() or not (root / "pyproject.toml").is_file():
        return []
    siblings = ("model", "frontend", "factors", "backend")
    return [str(root)] if all((root / s / "__init__.py").is_file() for s in siblings) else []


__path__ += _source_tree_path()
