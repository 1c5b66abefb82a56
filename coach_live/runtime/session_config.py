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
    capture_s = 120             # optional: seconds of raw frames kept per performer for capture_expert
    lag = 3                     # optional: fixed-lag smoothing in frames, 0..30 (docs/latency.md)
    stale_after_s = 0.25        # optional: feedback older than this is dropped, counted (0: never)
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

The processes of a whole session (``coach-live session CONFIG.toml`` starts and supervises
them; docs/session.md)::

    [broker]                    # optional: an XSUB/XPUB proxy every process meets at
    enabled = true              # ([endpoints] broker_frontend / broker_backend)
    [recorder]                  # optional: record every message of the session
    output = "takes/lab-{time}.session"   # relative to this file; {time} = the start, 20261221-093000
    [viewer]                    # optional
    mode = "window"             # or "headless" (no window: one snapshot after at_s seconds)
    snapshot = "snap.png"       # headless only; relative to this file
    at_s = 5.0
    args = ["--level", "segment"]   # more 'coach-live view' options
    [[drivers]]                 # one per device (or performer)
    kind = "natnet"             # a driver name: coach-live drive KIND
    performer = "p1"
    args = ["--server", "192.168.1.20"]   # the driver's own options (address, ports, suit, ...)
    required = true             # default: when it fails for good, the whole session stops
    [drivers.simulator]         # optional: start this simulator before the driver
    kind = "natnet"             # default: the driver's kind
    recording = "../../data/cmu_02_05.c3d"   # relative to this file
    args = ["--loop"]
    [[replays]]                 # optional: republish a recorded session (coach-live replay)
    session = "take1.session"   # relative to this file; a motion file plays as ``performer``
    performer = "p2"
    speed = 1.0
    loop = true
    required = true

Without ``[[engines]]`` the session has one engine process serving every performer, with
the ``[engine]`` settings.  ``[[engines]]`` shards the performers across engine processes (a
team: one process per core, or per host); each entry names one, and ``[engine]`` /
``[engine.settings]`` / ``[performers.<id>]`` stay the settings all of them share::

    [broker]
    enabled = true              # needed by several engines: drivers publish to the broker,
                                # each engine subscribes there to its own performers only
    [[engines]]
    name = "a"                  # the process engine-a, its status on status/engine-a
    performers = ["p1", "p2"]   # the performers it serves (each performer at most one engine)
    control = "tcp://127.0.0.1:5572"   # its own control socket (needed with several engines)
    [[engines]]
    name = "b"
    performers = ["p3", "p4"]
    control = "tcp://10.0.0.12:5572"
    remote = true               # runs on another host: 'coach-live engine --config THIS --engine b'
                                # there; the session here does not start it

An engine subscribes to exactly its performers' topics (``frame/<id>``, ``hello/<id>``), so the
broker sends each frame to one engine only; a frame for a performer no engine serves reaches
none.  Between hosts the broker and the control sockets bind beyond loopback, which needs
``[security] keys_dir`` (CurveZMQ; docs/session.md, *Several engines and hosts*).

Keys are strict: a misspelt key is an error naming the closest valid one.  Paths are relative
to the config file.  Command-line flags override the file.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..config import check_keys, load_toml
from ..errors import CoachLiveError, ConfigError
from ..wire import engine_process
from .bus import (BROKER_BACKEND, BROKER_FRONTEND, CONTROL_ENDPOINT, FEEDBACK_ENDPOINT,
                  FRAMES_ENDPOINT)
from .limits import EngineLimits
from .security import CurveKeys, load_keys

if TYPE_CHECKING:  # the engine is imported only when a config asks for it
    from ..engine.config import EngineConfig

#: Rigid placements a performer may pin (``EngineConfig.placement``).
PLACEMENTS = ("repetition", "once", "per_frame", "none")

#: Most frames ``[engine] lag`` / ``coach-live engine --lag`` may hold each match back: 30 frames
#: are 125 ms at 240 Hz, 300 ms at 100 Hz and 500 ms at 60 Hz, later than feedback that is to
#: guide a movement while it happens (docs/latency.md); it also bounds the back-pointer ring the
#: aligner keeps.  Offline ``coach-live compare --lag`` has no such limit.
MAX_LAG = 30

#: ``[viewer] mode`` values.
VIEWER_MODES = ("window", "headless")

DEFAULT_ENDPOINTS: dict[str, str] = {
    "frames": FRAMES_ENDPOINT, "feedback": FEEDBACK_ENDPOINT, "control": CONTROL_ENDPOINT,
    "broker_frontend": BROKER_FRONTEND, "broker_backend": BROKER_BACKEND,
}


@dataclass
class SimulatorSpec:
    """``[drivers.simulator]``: a device simulator started before its driver."""

    kind: str
    recording: Path
    args: list[str] = field(default_factory=list)


@dataclass
class DriverSpec:
    """One ``[[drivers]]`` entry: ``coach-live drive KIND ARGS --performer ID``."""

    kind: str
    performer: str
    args: list[str] = field(default_factory=list)
    required: bool = True
    simulator: SimulatorSpec | None = None


@dataclass
class ReplaySpec:
    """One ``[[replays]]`` entry: ``coach-live replay SESSION`` standing in for live drivers."""

    session: Path
    performer: str = "p1"
    speed: float = 1.0
    loop: bool = True
    required: bool = True


@dataclass
class ViewerSpec:
    """``[viewer]``: a window, or a headless viewer that leaves one snapshot."""

    mode: str = "window"
    snapshot: Path | None = None
    at_s: float = 5.0
    args: list[str] = field(default_factory=list)


@dataclass
class EngineSpec:
    """One engine process: the session's only one (``name`` "engine", serving every performer:
    ``performers`` None), or an ``[[engines]]`` entry serving ``performers`` only."""

    name: str = "engine"
    performers: list[str] | None = None
    #: its control endpoint (None: ``[endpoints] control``)
    control: str | None = None
    #: True: it runs on another host, started there (``coach-live engine --engine NAME``)
    remote: bool = False

    @property
    def process(self) -> str:
        """The process name: its ``status/<process>`` topic and its row in the session's table."""
        return engine_process(self.name)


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
    #: ``[engine] capture_s``: seconds of each performer's raw frames kept for ``capture_expert``
    capture_s: float | None = None
    #: ``[engine] lag``: the fixed-lag smoothing in frames (None: ``[engine.settings]`` or the default)
    lag: int | None = None
    #: ``[engine] stale_after_s``: feedback whose frame is older is dropped (0: never; None: the default)
    stale_after_s: float | None = None
    #: the engine processes (one serving everyone, unless ``[[engines]]`` shards the performers)
    engines: list[EngineSpec] = field(default_factory=lambda: [EngineSpec()])
    #: ``[broker] enabled``
    broker: bool = False
    drivers: list[DriverSpec] = field(default_factory=list)
    replays: list[ReplaySpec] = field(default_factory=list)
    #: ``[recorder] output`` (may hold ``{time}``), or None: nothing is recorded
    recording: Path | None = None
    viewer: ViewerSpec | None = None

    def server_keys(self) -> CurveKeys | None:
        """Keys for the binding side, or None when the config names no key folder."""
        return load_keys(self.keys_dir, "server") if self.keys_dir else None

    def client_keys(self) -> CurveKeys | None:
        """Keys for the connecting side, or None when the config names no key folder."""
        return load_keys(self.keys_dir, "client", self.client) if self.keys_dir else None

    @property
    def sharded(self) -> bool:
        """Whether ``[[engines]]`` names the engine processes (each serving its performers)."""
        return any(e.performers is not None for e in self.engines)

    @property
    def publish_at(self) -> str:
        """Where drivers and replays publish frames: the broker's front end when ``[broker]`` is
        enabled (every engine takes its performers there), else the engine's frames endpoint."""
        return self.endpoints["broker_frontend" if self.broker else "frames"]

    @property
    def subscribe_at(self) -> str:
        """Where viewers, recorders, taps and bridges subscribe: the broker's back end when
        ``[broker]`` is enabled (every engine's output is there), else the engine's feedback endpoint."""
        return self.endpoints["broker_backend" if self.broker else "feedback"]

    def control_endpoint(self, engine: EngineSpec) -> str:
        """Where ``engine`` answers control requests."""
        return engine.control or self.endpoints["control"]

    def control_for(self, performer: str | None) -> str:
        """The control endpoint of the engine serving ``performer`` (None, or one no engine
        serves: the first engine's)."""
        engine = self.engine_for(performer) if performer is not None else None
        return self.control_endpoint(engine or self.engines[0])

    def engine_named(self, name: str | None) -> EngineSpec:
        """The engine ``coach-live engine --engine NAME`` runs (None: the only one); ConfigError
        naming the choices when ``name`` is not one or is needed."""
        names = [e.name for e in self.engines]
        if name is None:
            if len(self.engines) > 1:
                raise ConfigError(f"{self.path} shards the performers across engines {', '.join(names)}; "
                                  "say which this process is: --engine NAME")
            return self.engines[0]
        for engine in self.engines:
            if engine.name == name:
                return engine
        where = f"{self.path}" if self.path else "the default config (no --config)"
        raise ConfigError(f"--engine {name!r}: {where} has no such engine; it has {', '.join(names)}")

    def engine_for(self, performer: str) -> EngineSpec | None:
        """The engine serving ``performer`` (None: none does)."""
        for engine in self.engines:
            if engine.performers is None or performer in engine.performers:
                return engine
        return None

    def engine_config(self) -> EngineConfig | None:
        """The ``[engine.settings]`` table, with ``[engine] lag`` when given, as an EngineConfig,
        or None to use the defaults."""
        if not self.engine_settings and self.lag is None:
            return None
        from ..engine.config import EngineConfig

        settings = self.engine_settings if self.lag is None else {**self.engine_settings, "lag": self.lag}
        return EngineConfig.from_dict(settings, f"[engine.settings] of {self.path}")


def check_lag(value: object, what: str) -> int:
    """A fixed lag for the live engine: a whole number of frames 0..:data:`MAX_LAG` (a bool, a
    float or a string is not one); ConfigError in one line naming ``what`` (the key or flag)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_LAG:
        raise ConfigError(f"{what} must be a whole number of frames from 0 to {MAX_LAG} "
                          f"(docs/latency.md), not {value!r}")
    return value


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
    check_keys(doc, {"name", "description", "endpoints", "security", "engine", "engines", "performers",
                     "broker", "recorder", "viewer", "drivers", "replays"}, where)
    cfg = SessionConfig(path=p, name=str(doc.get("name", "")))
    for table in ("endpoints", "security", "engine", "performers", "broker", "recorder", "viewer"):
        if table in doc and not isinstance(doc[table], dict):
            raise ConfigError(f"'{table}' in {where} must be a table ([{table}])")
    for table in ("drivers", "replays", "engines"):
        if table in doc and not (isinstance(doc[table], list) and all(isinstance(t, dict) for t in doc[table])):
            raise ConfigError(f"'{table}' in {where} must be a list of tables ([[{table}]])")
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
    check_keys(eng, {"expert", "expert_dirs", "settings", "limits", "capture_s", "lag", "stale_after_s"},
               f"[engine] of {where}")
    if "stale_after_s" in eng:
        stale = eng["stale_after_s"]
        if isinstance(stale, bool) or not isinstance(stale, (int, float)) or not 0 <= stale < math.inf:
            raise ConfigError(f"'stale_after_s' in [engine] of {where} must be a number of seconds, 0 for never "
                              f"dropping late feedback, not {stale!r}")
        cfg.stale_after_s = float(stale)
    if "lag" in eng:
        cfg.lag = check_lag(eng["lag"], f"'lag' in [engine] of {where}")
    if "capture_s" in eng:
        # the engine's own check (only a config that sets it pays the import), worded for the config
        from ..engine.capture import MAX_CAPTURE_S, check_capture_seconds

        cap = eng["capture_s"]
        try:
            cfg.capture_s = check_capture_seconds(cap)
        except CoachLiveError:
            raise ConfigError(f"'capture_s' in [engine] of {where} must be a positive number of seconds "
                              f"up to {MAX_CAPTURE_S:g}, not {cap!r}") from None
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
        if "lag" in cfg.engine_settings:       # the live engine's limit, whichever table sets it
            if cfg.lag is not None:
                raise ConfigError(f"'lag' is set in both [engine] and [engine.settings] of {where}; keep "
                                  "the one in [engine]")
            check_lag(cfg.engine_settings["lag"], f"'lag' in [engine.settings] of {where}")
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
    _processes(doc, cfg, p, where)
    if "engines" in doc:
        cfg.engines = _engines(doc["engines"], cfg, where)
    return cfg


#: An ``[[engines]]`` name: it becomes a process name and a topic (``status/engine-<name>``).
_ENGINE_NAME = re.compile(r"[a-z0-9][a-z0-9_-]{0,31}")


def _engines(tables: list[dict], cfg: SessionConfig, where: str) -> list[EngineSpec]:
    """The ``[[engines]]`` list: names, performers (each served by one engine), control endpoints."""
    if not tables:
        raise ConfigError(f"[[engines]] of {where} is empty; drop it (one engine serves everyone) or add an entry")
    engines: list[EngineSpec] = []
    served: dict[str, str] = {}
    for k, table in enumerate(tables):
        w = f"[[engines]] entry {k + 1} of {where}"
        check_keys(table, {"name", "performers", "control", "remote"}, w)
        for key in ("name", "performers"):
            if key not in table:
                raise ConfigError(f"{w} has no '{key}'; add " + ('name = "a"' if key == "name" else 'performers = ["p1"]'))
        name = _str(table, "name", w)
        if not _ENGINE_NAME.fullmatch(name):
            raise ConfigError(f"name {name!r} in {w} is invalid: use 1-32 lower-case letters, digits, _ or -, "
                              "starting with a letter or digit (e.g. \"a\", \"host2\")")
        if any(e.name == name for e in engines):
            raise ConfigError(f"engine name {name!r} is used twice in [[engines]] of {where}")
        perfs = table["performers"]
        if not isinstance(perfs, list) or not perfs or not all(isinstance(x, str) and x for x in perfs):
            raise ConfigError(f"'performers' in {w} must be a non-empty list of performer ids, "
                              f"e.g. [\"p1\", \"p2\"], not {perfs!r}")
        for pid in perfs:
            if pid in served:
                raise ConfigError(f"performer {pid!r} is served by both engine {served[pid]!r} and {name!r} "
                                  f"in [[engines]] of {where}; give each performer one engine")
            served[pid] = name
        control = _str(table, "control", w) if "control" in table else None
        engines.append(EngineSpec(name=name, performers=list(perfs), control=control,
                                  remote=_bool(table, "remote", w, False)))
    if len(engines) > 1:
        missing = [e.name for e in engines if e.control is None]
        if missing:
            raise ConfigError(f"engine {', '.join(map(repr, missing))} in [[engines]] of {where} has no 'control'; "
                              "with several engines each needs its own, e.g. control = \"tcp://127.0.0.1:5572\"")
        if not cfg.broker:
            raise ConfigError(f"{where} has several [[engines]] but no broker: drivers meet every engine at the "
                              "broker; add [broker] enabled = true")
    controls = [cfg.control_endpoint(e) for e in engines]
    twice = sorted({c for c in controls if controls.count(c) > 1})
    if twice:
        raise ConfigError(f"control endpoint {', '.join(twice)} is given to more than one engine in {where}")
    streamed = [d.performer for d in cfg.drivers] + [r.performer for r in cfg.replays if r.session.suffix != ".session"]
    unserved = sorted({*cfg.performers, *cfg.placements, *streamed} - set(served))   # a session keeps its own ids
    if unserved:
        raise ConfigError(f"performer {', '.join(unserved)} is served by no engine in [[engines]] of {where}; "
                          "add it to one entry's performers")
    return engines


def _processes(doc: dict, cfg: SessionConfig, p: Path, where: str) -> None:
    """The ``[broker]``, ``[recorder]``, ``[viewer]``, ``[[drivers]]`` and ``[[replays]]`` tables."""
    broker = doc.get("broker", {})
    check_keys(broker, {"enabled"}, f"[broker] of {where}")
    cfg.broker = _bool(broker, "enabled", f"[broker] of {where}", "broker" in doc)
    rec = doc.get("recorder")
    if rec is not None:
        w = f"[recorder] of {where}"
        check_keys(rec, {"enabled", "output"}, w)
        if "output" not in rec:
            raise ConfigError(f"{w} has no 'output'; add output = \"NAME.session\" (relative to the config)")
        if _bool(rec, "enabled", w, True):
            cfg.recording = _path(_str(rec, "output", w), p)
    view = doc.get("viewer")
    if view is not None:
        w = f"[viewer] of {where}"
        check_keys(view, {"enabled", "mode", "snapshot", "at_s", "args"}, w)
        spec = ViewerSpec(mode=_str(view, "mode", w) if "mode" in view else "window", args=_args(view, w))
        if spec.mode not in VIEWER_MODES:
            raise ConfigError(f"mode {spec.mode!r} in {w} is unknown; use one of {', '.join(VIEWER_MODES)}")
        if spec.mode == "headless":
            if "snapshot" not in view:
                raise ConfigError(f"{w}: a headless viewer needs snapshot = \"FILE.png\"")
            spec.snapshot = _path(_str(view, "snapshot", w), p)
        if "at_s" in view:
            spec.at_s = _number(view, "at_s", w)
        if _bool(view, "enabled", w, True):
            cfg.viewer = spec
    performers: list[str] = []
    for k, table in enumerate(doc.get("drivers", [])):
        w = f"[[drivers]] entry {k + 1} of {where}"
        check_keys(table, {"kind", "performer", "args", "required", "simulator"}, w)
        for key in ("kind", "performer"):
            if key not in table:
                raise ConfigError(f"{w} has no '{key}'; add {key} = \"...\"")
        drv = DriverSpec(kind=_str(table, "kind", w), performer=_str(table, "performer", w),
                         args=_args(table, w), required=_bool(table, "required", w, True))
        if "simulator" in table:
            sim, ws = table["simulator"], f"[drivers.simulator] of {w}"
            if not isinstance(sim, dict):
                raise ConfigError(f"'simulator' in {w} must be a table ([drivers.simulator])")
            check_keys(sim, {"kind", "recording", "args"}, ws)
            if "recording" not in sim:
                raise ConfigError(f"{ws} has no 'recording'; add recording = \"FILE\" (relative to the config)")
            drv.simulator = SimulatorSpec(kind=_str(sim, "kind", ws) if "kind" in sim else drv.kind,
                                          recording=_path(_str(sim, "recording", ws), p), args=_args(sim, ws))
        performers.append(drv.performer)
        cfg.drivers.append(drv)
    for k, table in enumerate(doc.get("replays", [])):
        w = f"[[replays]] entry {k + 1} of {where}"
        check_keys(table, {"session", "performer", "speed", "loop", "required"}, w)
        if "session" not in table:
            raise ConfigError(f"{w} has no 'session'; add session = \"FILE.session\" (relative to the config)")
        rep = ReplaySpec(session=_path(_str(table, "session", w), p), loop=_bool(table, "loop", w, True),
                         required=_bool(table, "required", w, True))
        if "performer" in table:
            rep.performer = _str(table, "performer", w)
        if "speed" in table:
            rep.speed = _number(table, "speed", w)
        performers.append(rep.performer)
        cfg.replays.append(rep)
    twice = sorted({pid for pid in performers if performers.count(pid) > 1})
    if twice:
        raise ConfigError(f"performer {', '.join(twice)} is given to more than one driver or replay in {where}; "
                          "give each its own performer id")


def _path(text: str, config_path: Path) -> Path:
    """A path from the config: ``~`` expanded, relative ones relative to the config file."""
    path = Path(text).expanduser()
    return path if path.is_absolute() else config_path.parent / path


def _bool(table: dict, key: str, where: str, default: bool) -> bool:
    value = table.get(key, default)
    if not isinstance(value, bool):
        raise ConfigError(f"'{key}' in {where} must be true or false, not {value!r}")
    return value


def _number(table: dict, key: str, where: str) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < float("inf"):
        raise ConfigError(f"'{key}' in {where} must be a number >= 0, not {value!r}")
    return float(value)


def _args(table: dict, where: str) -> list[str]:
    """``args``: more command-line options, a list of strings (absent: none)."""
    value = table.get("args", [])
    if not isinstance(value, list) or not all(isinstance(a, str) for a in value):
        raise ConfigError(f"'args' in {where} must be a list of strings, e.g. [\"--loop\"], not {value!r}")
    return list(value)


def _resolve(spec: str, config_path: Path) -> str:
    """A relative expert *file* is relative to the config; a bare name stays a stored expert's name."""
    candidate = config_path.parent / spec
    if ("/" in spec or "." in Path(spec).name) and not Path(spec).is_absolute() and candidate.exists():
        return str(candidate)
    return spec
