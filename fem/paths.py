"""Where the toolkit finds what it ships and where it keeps what it writes.

- Shipped data (the champion surrogate, the planning page's assets) travels inside the installed packages
  and is found relative to them, never relative to the working directory.
- State the toolkit writes (the MLflow store, campaign results, caches, reports, trained models) goes under
  one home: ``$TARGETMOTION_HOME`` if set, else the platform's per-user data directory
  (``platformdirs.user_data_dir("targetmotion")``, ``~/.local/share/targetmotion`` on Linux). A flag that
  names a path, or ``MLFLOW_TRACKING_URI`` for tracking, overrides it. The repository's own scripts and
  ``make`` targets set ``TARGETMOTION_HOME=runs`` so that their results land in the committed tree.

>>> home_path("campaigns") == state_home() / "campaigns"
True
>>> (package_data("surrogate", "champion") / "surrogate.json").is_file()
True
"""

from __future__ import annotations

import os
from pathlib import Path

HOME_ENV = "TARGETMOTION_HOME"
APP = "targetmotion"


def state_home() -> Path:
    """The directory the toolkit writes into (not created here: only a command that writes creates it)."""
    value = os.environ.get(HOME_ENV, "").strip()
    if value:
        return Path(value).expanduser()
    import platformdirs

    return Path(platformdirs.user_data_dir(APP, appauthor=False))


def home_path(*parts: str) -> Path:
    """A path under the state home, e.g. ``home_path("campaigns")``."""
    return state_home().joinpath(*parts)


def package_data(package: str, *parts: str) -> Path:
    """A file or directory shipped inside ``package`` (a regular, unzipped install)."""
    from importlib.resources import files

    return Path(str(files(package).joinpath(*parts)))
