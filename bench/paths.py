"""Where the project's data, model sources and built FMUs live.

In a source checkout (editable install) everything is found relative to the repository root. A
non-editable install carries copies inside the package (``bench/_data``, ``bench/_models``,
``bench/_fmus``), made by the build step. ``DRILLBENCH_DATA`` and ``DRILLBENCH_FMU_DIR`` override.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
_REPO_ROOT = PACKAGE_DIR.parent


def _in_source_tree() -> bool:
    return (_REPO_ROOT / "models").is_dir() and (_REPO_ROOT / "pyproject.toml").is_file()


def data_dir() -> Path:
    """Folder holding ``rocks.toml``, ``plants.toml``, ``scenarios/`` and ``rigs/``."""
    if "DRILLBENCH_DATA" in os.environ:
        return Path(os.environ["DRILLBENCH_DATA"])
    if _in_source_tree():
        return _REPO_ROOT / "data"
    return PACKAGE_DIR / "_data"


def models_dir() -> Path:
    """Folder holding the FMU C sources (one folder per model plus ``framework/`` and ``common/``)."""
    if _in_source_tree():
        return _REPO_ROOT / "models"
    return PACKAGE_DIR / "_models"


def fmu_dir() -> Path:
    """Folder the built ``.fmu`` files are written to and read from."""
    if "DRILLBENCH_FMU_DIR" in os.environ:
        return Path(os.environ["DRILLBENCH_FMU_DIR"])
    if _in_source_tree():
        return _REPO_ROOT / "fmus"
    return PACKAGE_DIR / "_fmus"
