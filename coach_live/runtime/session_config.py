"""TOML session configs: endpoints, keys and per-performer experts for one lab setup.

Example (``configs/sessions/*.toml`` hold working ones)::

    name = "two athletes, drop jumps"
    [endpoints]                 # every key optional; defaults are loopback
    frames = "tcp://127.0.0.1:5560"
    feedback = "tcp://127.0.0.1:5561"
    control = "tcp://127.0.0.1:5562"
    [security]
    keys_dir = "keys"           # made by 'coach-live keys generate keys'; relative to this file
    client = "client"           # which client key pair this machine uses
    [engine]
    expert = "DJ1"              # default expert for performers not listed below
    expert_dirs = ["experts"]   # optional: folders load_expert may read (relative to this file)
    [engine.settings]           # any EngineConfig field
    sensitivity_m = 0.03
    [engine.limits]             # optional; runtime.limits.EngineLimits (defaults shown)
    max_performers = 64
    clock_back_tolerance_s = 0.1
    max_time_gap_s = 2.0
    [performers.p2]
    expert = "squats1"
    placement = "once"          # optional: pins this performer's rigid placement (see below)

A performer's ``placement`` ("repetition", "once", "per_frame" or "none"; docs/placement.md)
overrides both ``[engine.settings]``
and the engine's choice for inertial learners (an inertial suit does not measure where the body
is in the room, so the engine places each of its frames: ``per_frame``).  A performer table needs
``expert``, ``placement`` or both.

Keys are strict: a misspelt key is an error naming the closest valid one.  Command-line flags
override the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..config import check_keys, load_toml
from ..errors import ConfigError
from .bus import (BROKER_BACKEND, BROKER_FRONTEND, CONTROL_ENDPOINT, FEEDBACK_ENDPOINT,
                  FRAMES_ENDPOINT)
from .limits import EngineLimits
from .security import CurveKeys, load_keys

if TYPE_CHECKING:  # the engine is imported only when a config asks for it
    from ..engine.config import EngineConfig

#: Rigid placements a performer may pin (``EngineConfig.placement``).
PLACEMENTS = ("repetition", "once", "per_frame", "none")

DEFAULT_ENDPOINTS: dict[str, str] = {
    "frames": FRAMES_ENDPOINT, "feedback": FEEDBACK_ENDPOINT, "control": CONTROL_ENDPOINT,
    "broker_frontend": BROKER_FRONTEND, "broker_backend": BROKER_BACKEND,
}


@dataclass
class SessionConfig:
    """A parsed session config (all defaults when no file is given)."""

    path: Path | None = None
    name: str = ""
    endpoints: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_ENDPOINTS))
    keys_dir: Path | None = None
    client: str = "client"
    expert: str | None = None
    performers: dict[str, str] = field(default_factory=dict)
    #: performer id → placement set explicitly for it (``[performers.<id>] placement``)
    placements: dict[str, str] = field(default_factory=dict)
    engine_settings: dict[str, Any] = field(default_factory=dict)
    #: ``[engine.limits]``: what the engine accepts from its peers
    engine_limits: EngineLimits = field(default_factory=EngineLimits)
    #: ``[engine] expert_dirs``: folders whose files the control command ``load_expert`` may read
    expert_dirs: list[Path] = field(default_factory=list)

    def server_keys(self) -> CurveKeys | None:
        """Keys for the binding side, or None when the config names no key folder."""
        return load_keys(self.keys_dir, "server") if self.keys_dir else None

    def client_keys(self) -> CurveKeys | None:
        """Keys for the connecting side, or None when the config names no key folder."""
        return load_keys(self.keys_dir, "client", self.client) if self.keys_dir else None

    def engine_config(self) -> EngineConfig | None:
        """The ``[engine.settings]`` table as an EngineConfig, or None to use the defaults."""
        if not self.engine_settings:
            return None
        from ..engine.config import EngineConfig

        return EngineConfig.from_dict(self.engine_settings, f"[engine.settings] of {self.path}")


def _str(table: dict, key: str, where: str) -> str:
    value = table[key]
    if not isinstance(value, str) or not value:
        raise ConfigError(f"'{key}' in {where} must be a non-empty string, not {value!r}")
    return value


def load_session_config(path: str | Path | None) -> SessionConfig:
    """Parse ``path`` (None: the defaults)."""
    if path is None:
        return SessionConfig()
    p = Path(path)
    doc = load_toml(p)
    where = f"session config '{p}'"
    check_keys(doc, {"name", "description", "endpoints", "security", "engine", "performers"}, where)
    cfg = SessionConfig(path=p, name=str(doc.get("name", "")))
    for table in ("endpoints", "security", "engine", "performers"):
        if table in doc and not isinstance(doc[table], dict):
            raise ConfigError(f"'{table}' in {where} must be a table ([{table}])")
    eps = doc.get("endpoints", {})
    check_keys(eps, set(DEFAULT_ENDPOINTS), f"[endpoints] of {where}")
    for key in eps:
        cfg.endpoints[key] = _str(eps, key, f"[endpoints] of {where}")
    sec = doc.get("security", {})
    check_keys(sec, {"keys_dir", "client"}, f"[security] of {where}")
    if "keys_dir" in sec:
        kd = Path(_str(sec, "keys_dir", f"[security] of {where}"))
        cfg.keys_dir = kd if kd.is_absolute() else p.parent / kd
    if "client" in sec:
        cfg.client = _str(sec, "client", f"[security] of {where}")
    eng = doc.get("engine", {})
    check_keys(eng, {"expert", "expert_dirs", "settings", "limits"}, f"[engine] of {where}")
    if "expert_dirs" in eng:
        dirs = eng["expert_dirs"]
        if not isinstance(dirs, list) or not all(isinstance(d, str) and d for d in dirs):
            raise ConfigError(f"'expert_dirs' in [engine] of {where} must be a list of folder names, not {dirs!r}")
        cfg.expert_dirs = [Path(d) if Path(d).is_absolute() else p.parent / d for d in dirs]
    if "expert" in eng:
        cfg.expert = _resolve(_str(eng, "expert", f"[engine] of {where}"), p)
    if "settings" in eng:
        if not isinstance(eng["settings"], dict):
            raise ConfigError(f"'settings' in [engine] of {where} must be a table ([engine.settings])")
        cfg.engine_settings = dict(eng["settings"])
    if "limits" in eng:
        if not isinstance(eng["limits"], dict):
            raise ConfigError(f"'limits' in [engine] of {where} must be a table ([engine.limits])")
        cfg.engine_limits = EngineLimits.from_table(eng["limits"], f"[engine.limits] of {where}")
    for pid, table in doc.get("performers", {}).items():
        w = f"[performers.{pid}] of {where}"
        if not isinstance(table, dict):
            raise ConfigError(f"{w} must be a table with 'expert = \"NAME|FILE\"'")
        check_keys(table, {"expert", "placement"}, w)
        if "expert" not in table and "placement" not in table:
            raise ConfigError(f"{w} has no 'expert' (nor 'placement'); add expert = \"NAME\" "
                              "(a stored expert) or a file")
        if "expert" in table:
            cfg.performers[pid] = _resolve(_str(table, "expert", w), p)
        if "placement" in table:
            placement = _str(table, "placement", w)
            if placement not in PLACEMENTS:
                raise ConfigError(f"placement {placement!r} in {w} is unknown; "
                                  f"use one of {', '.join(PLACEMENTS)}")
            cfg.placements[pid] = placement
    return cfg


def _resolve(spec: str, config_path: Path) -> str:
    """A relative expert *file* is relative to the config; a bare name stays a stored expert's name."""
    candidate = config_path.parent / spec
    if ("/" in spec or "." in Path(spec).name) and not Path(spec).is_absolute() and candidate.exists():
        return str(candidate)
    return spec
