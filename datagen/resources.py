"""Where the project's data folders (``pipelines/``, ``datasets/schema/``) are.

They live at the top of the checkout, beside the packages, so source and editable
installs read them in place. A wheel cannot put top-level folders next to the packages,
so it installs copies under ``<prefix>/share/rlmm-datagen/`` (``data-files`` in
``pyproject.toml``); without this lookup ``pip install .`` gave a package that failed at
import, looking for ``site-packages/datasets/schema/VERSION``.
"""

from __future__ import annotations

import site
import sys
import sysconfig
from pathlib import Path

DIST = "rlmm-datagen"
_CHECKOUT = Path(__file__).resolve().parents[1]


def resource_dir(rel: str) -> Path:
    """The folder ``rel`` (e.g. ``"datasets/schema"``) of this installation."""
    if (_CHECKOUT / "pyproject.toml").is_file() and (_CHECKOUT / rel).is_dir():
        return _CHECKOUT / rel
    shares = [Path(b) / "share" / DIST for b in dict.fromkeys([sysconfig.get_path("data"), sys.prefix, site.getuserbase()])]
    for share in shares:
        if (share / rel).is_dir():
            return share / rel
    where = ", ".join(map(str, shares))
    raise RuntimeError(f"{DIST}: its data folder {rel!r} is missing (looked in the checkout {_CHECKOUT} and in {where}); "
                       "reinstall the package")


def named_toml(path_or_name: str | Path, folder: Path) -> Path:
    """A config argument as a file: a path as given, or a bare name (no suffix, not a file
    here: a folder called ``tiny`` in the cwd is not a config) as ``folder/<name>.toml``."""
    p = Path(path_or_name)
    return p if p.suffix or p.is_file() else folder / f"{p.name}.toml"
