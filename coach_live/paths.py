"""Where coach_live finds its configs, bundled data and user data."""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def configs_dir() -> Path:
    """The ``configs/`` folder (marker sets, suits, sessions): ``$COACH_LIVE_CONFIGS``, else the
    package's own (the checkout's top-level ``configs/`` links to it)."""
    env = os.environ.get("COACH_LIVE_CONFIGS")
    return Path(env) if env else _PACKAGE / "configs"


def bundled_data_dir() -> Path:
    """Real sample data shipped inside the package (each file with its licence beside it)."""
    return _PACKAGE / "data"


def user_data_dir() -> Path:
    """Per-user data (stored experts): ``$COACH_LIVE_HOME``, else ``$XDG_DATA_HOME/coach_live``."""
    env = os.environ.get("COACH_LIVE_HOME")
    if env:
        return Path(env)
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "coach_live"
