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
    bases = [sysconfig.get_path("data"), sys.prefix, site.getuserbase()]
    for base in dict.fromkeys(bases):
        p = Path(base) / "share" / DIST / rel
        if p.is_dir():
            return p
    where = ", ".join(str(Path(b) / "share" / DIST) for b in dict.fromkeys(bases))
    raise RuntimeError(f"{DIST}: its data folder {rel!r} is missing (looked in the checkout {_CHECKOUT} and in {where}); "
                       "reinstall the package")
