"""``coach-live session CONFIG.toml [--check] [--seconds S]``: a whole set-up from one session config.

The config (:mod:`coach_live.runtime.session_config`, docs/session.md) names the processes; this
command turns each into a ``coach-live`` command line and hands them to the supervisor
(:mod:`coach_live.runtime.supervisor`) in dependency order: broker → engine → recorder →
simulators → drivers and replays → viewer.  Drivers, simulators, replays, the engine and the
broker are restarted with back-off when they die; the recorder too, into the next segment of
its session file (``NAME.2.session``, …), so no recorded byte is ever overwritten.  The session
ends on Ctrl-C or SIGTERM, when the viewer window is closed, after ``--seconds``, or when a
required process fails for good (exit code 2 and that reason in one line).

While it runs, a status table (per process: state, restarts, rate, dropped, latency; per
performer: expert, repetition, last score) is redrawn twice a second on a terminal; to a pipe or
a log it writes one line per change instead.  Its numbers are what the processes publish already:
``status/engine`` (each engine's ``status/engine-<name>`` when ``[[engines]]`` shards the
performers), the driver status the engine relays (``status/drive-*``), and the
repetition events (``event/<performer>``), all on the engine's output (or the broker's back end).

``--check`` starts nothing: it validates the config, the recordings and devices it names, the
ports the session would bind, the keys and the experts, prints each process's command line in
order, and exits 2 with one line per problem.
"""

from __future__ import annotations

import argparse
import glob
import os
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence
from urllib.parse import urlsplit

from .. import wire
from ..errors import CoachLiveError
from ..runtime.session_config import DriverSpec, SessionConfig, load_session_config
from ..runtime.supervisor import ENGINE_READY_S, ProcessSpec, RestartPolicy, Supervisor, free_ports, raise_on_signals

#: The ready line each command prints once its sockets are open ("": its first line).
READY_TEXT = {"broker": "coach-live broker: publishers", "engine": "coach-live engine: frames",
              "recorder": "coach-live record: writing"}
#: What every coach-live command's one-line error holds (``coach-live NAME: error: ...``).
ERROR_TEXT = ": error: "
#: Driver kind → its options that name a device path: value → the path (serial ports, buses).
#: (MVN's and QTM's ``--port`` is a network port, not a device.)
DEVICE_OPTIONS: dict[str, dict[str, Callable[[str], str]]] = {
    "xbus": {"--port": lambda v: v.partition("=")[2] or v,
             "--bus": lambda v: v.rpartition("=")[0] or v},
}
#: HID drivers: kind → the module with the device's VENDOR_ID and PRODUCT_IDS.
HID_PROTOCOLS = {"joycon": "drivers.joycon.protocol", "dualsense": "drivers.dualsense.protocol"}
REFRESH_S = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", metavar="CONFIG.toml", help="session config (configs/sessions/*.toml)")
    parser.add_argument("--check", action="store_true",
                        help="validate the config, recordings, devices, ports, keys and experts and print "
                             "what would run, without starting anything")
    parser.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    parser.add_argument("--record", metavar="SESSION", help="record to this file instead of [recorder] output")
    parser.add_argument("--logs", default="coach-live-session", metavar="DIR",
                        help="folder for each process's log (default ./coach-live-session)")
    parser.add_argument("--restarts", type=int, default=RestartPolicy.max_failures, metavar="N",
                        help="a process that dies N times within --window has failed for good (default "
                             f"{RestartPolicy.max_failures})")
    parser.add_argument("--window", type=float, default=RestartPolicy.window_s, metavar="S",
                        help=f"the window for --restarts, seconds (default {RestartPolicy.window_s:g})")
    parser.add_argument("--free-ports", action="store_true",
                        help="bind every endpoint on a free port of its host instead of the config's (to try a "
                             "config beside a running session)")


def coach_live_argv(args: Sequence[str]) -> list[str]:
    """The command line of ``coach-live ARGS`` run by this Python."""
    return [sys.executable, "-m", "coach_live", *args]


# ---------------------------------------------------------------------- the processes


@dataclass
class Wiring:
    """Where each kind of process meets the others (with a broker, everyone meets there)."""

    frames_out: str      #: where drivers and replays publish
    engine: list[str]    #: the engines' frame and output endpoint options (each adds its --control)
    subscribe: str       #: where the recorder, viewer, drivers' commands and the status table listen
    binds: list[str] = field(default_factory=list)   #: the endpoints the session binds


def wiring(cfg: SessionConfig) -> Wiring:
    ep = cfg.endpoints
    controls = [cfg.control_endpoint(e) for e in cfg.engines if not e.remote]
    if cfg.broker:
        return Wiring(ep["broker_frontend"], ["--frames", ep["broker_backend"], "--connect-frames", "--feedback",
                                              ep["broker_frontend"], "--connect-feedback"],
                      ep["broker_backend"], [ep["broker_frontend"], ep["broker_backend"], *controls])
    return Wiring(ep["frames"], ["--frames", ep["frames"], "--feedback", ep["feedback"]],
                  ep["feedback"], [ep["frames"], ep["feedback"], *controls])


def recording_path(cfg: SessionConfig, override: str | None) -> Path | None:
    """The session file of this run: ``--record``, else ``[recorder] output`` with ``{time}`` filled in."""
    if override:
        return Path(override)
    if cfg.recording is None:
        return None
    return cfg.recording.with_name(cfg.recording.name.replace("{time}", time.strftime("%Y%m%d-%H%M%S")))


def plan(cfg: SessionConfig, recording: Path | None, *, window: bool) -> list[list[ProcessSpec]]:
    """The session's processes in stages, each started once the one before it is ready: broker,
    engine, recorder, simulators, drivers and replays, viewer; ``window``: a display is there for
    a viewer window."""
    w = wiring(cfg)
    config = ["--config", str(cfg.path.absolute())]
    stages = [_broker(cfg, config), _engines(cfg, w, config), _recorder(recording, w, config),
              [_spec(f"sim-{d.performer}", "simulator", ["simulate", d.simulator.kind,
                                                         str(d.simulator.recording.absolute()), *d.simulator.args],
                     required=d.required) for d in cfg.drivers if d.simulator is not None]]
    stages.append([_spec(f"driver-{d.performer}", f"driver {d.kind}",
                         ["drive", d.kind, *d.args, "--performer", d.performer, "--frames", w.frames_out,
                          "--commands", w.subscribe, *config], required=d.required) for d in cfg.drivers]
                  + [_spec(f"replay-{r.performer}", "replay",
                           ["replay", str(r.session.absolute()), "--frames", w.frames_out, "--performer", r.performer,
                            "--speed", f"{r.speed:g}", *(["--loop"] if r.loop else []), *config],
                           required=r.required, ready_text=None, finishes=not r.loop) for r in cfg.replays])
    stages.append(_viewer(cfg, w, config, window))
    for spec in (spec for stage in stages for spec in stage):   # relative paths in args: from the config's folder
        spec.cwd = cfg.path.parent.absolute()
    return [stage for stage in stages if stage]


def _broker(cfg: SessionConfig, config: list[str]) -> list[ProcessSpec]:
    if not cfg.broker:
        return []
    return [_spec("broker", "broker", ["broker", "--frontend", cfg.endpoints["broker_frontend"],
                                       "--backend", cfg.endpoints["broker_backend"], *config])]


def _engines(cfg: SessionConfig, w: Wiring, config: list[str]) -> list[ProcessSpec]:
    """The engine processes this host runs: the only one, or each ``[[engines]]`` entry that is
    not ``remote`` (started on its own host)."""
    return [_spec(e.process, "engine", ["engine", *w.engine, "--control", cfg.control_endpoint(e),
                                        *(["--engine", e.name] if cfg.sharded else []), *config], ready_s=ENGINE_READY_S)
            for e in cfg.engines if not e.remote]


def _recorder(recording: Path | None, w: Wiring, config: list[str]) -> list[ProcessSpec]:
    """The recorder: the first start writes ``recording`` (which :func:`run` found absent), each
    restart the next segment of it (never an existing file)."""
    from ..io.session import next_segment

    if recording is None:
        return []
    record, recording = ["--connect", w.subscribe, *config], recording.absolute()

    def argv(start: int) -> list[str]:
        return coach_live_argv(["record", "-o", str(recording if start == 1 else next_segment(recording)), *record])
    return [ProcessSpec("recorder", argv, ready_text=READY_TEXT["recorder"], error_text=ERROR_TEXT, restart=True,
                        role="recorder")]


def _viewer(cfg: SessionConfig, w: Wiring, config: list[str], window: bool) -> list[ProcessSpec]:
    """A window (closing it ends the session; a crash restarts it; a machine without GL goes on
    without it), or a headless one-snapshot viewer."""
    view = cfg.viewer
    if view is None or not (window or view.mode == "headless"):
        return []
    argv = ["view", "--feedback", w.subscribe, "--control", _viewer_control(cfg, view.args), *config, *view.args]
    if view.mode == "headless":
        return [_spec("viewer", "viewer", [*argv, "--headless", "--snapshot", str(view.snapshot.absolute()), "--at",
                                           f"{view.at_s:g}"], restart=False, required=False, ready_text=None,
                      finishes=True)]
    return [_spec("viewer", "viewer", argv, ready_text=None, required=False, ends_session=True)]


def _viewer_control(cfg: SessionConfig, args: list[str]) -> str:
    """The control endpoint of the engine serving the performer the viewer shows (its
    ``--performer``, else the first driver's or replay's), where its toggles go."""
    shown = next((args[k + 1] for k, a in enumerate(args[:-1]) if a == "--performer"), None)
    return cfg.control_for(shown or next((x.performer for x in (*cfg.drivers, *cfg.replays)), None))


def _spec(name: str, role: str, args: list[str], *, required: bool = True, restart: bool = True,
          ready_text: str | None = "", ready_s: float | None = None, ends_session: bool = False,
          finishes: bool = False) -> ProcessSpec:
    """``coach-live ARGS`` as a supervised child, ready at its command's ready line."""
    spec = ProcessSpec(name, lambda _n: coach_live_argv(args), ready_text=READY_TEXT.get(role, ready_text),
                       error_text=ERROR_TEXT, restart=restart, required=required, finishes=finishes,
                       ends_session=ends_session, role=role)
    if ready_s is not None:
        spec.ready_s = ready_s
    return spec


def _shown(argv: list[str]) -> str:
    """A child's command line as a user would type it."""
    return " ".join(["coach-live", *argv[3:]] if argv[:3] == coach_live_argv([]) else argv)


def with_free_ports(cfg: SessionConfig) -> None:
    """Give every TCP endpoint of ``cfg`` (the engines' own control endpoints too) a free port
    on its host, each a different one."""
    parts = {key: urlsplit(ep) for key, ep in cfg.endpoints.items()}
    tcp = {key: p.hostname for key, p in parts.items() if p.scheme == "tcp"}
    own = [e for e in cfg.engines if e.control is not None and urlsplit(e.control).scheme == "tcp"]
    ports = free_ports(len(tcp) + len(own))
    for (key, host), port in zip(tcp.items(), ports):
        cfg.endpoints[key] = f"tcp://{host}:{port}"
    for engine, port in zip(own, ports[len(tcp):]):
        engine.control = f"tcp://{urlsplit(engine.control).hostname}:{port}"


# ---------------------------------------------------------------------- --check


def problems(cfg: SessionConfig, recording: Path | None) -> list[str]:
    """One line per thing that would stop this session from running as configured."""
    from drivers import DRIVERS
    from simulators import SIMULATORS

    out: list[str] = [why] if (why := _feed_problem(cfg)) else []
    readable: dict[Path, str | None] = {}
    for drv in cfg.drivers:
        out += _registered(drv.kind, DRIVERS, "driver", drv.performer)
        if drv.simulator is not None:
            out += _registered(drv.simulator.kind, SIMULATORS, "simulator", drv.performer)
            why = readable.setdefault(drv.simulator.recording, _recording_problem(drv.simulator.recording))
            if why:
                out.append(f"simulator for {drv.performer}: {why}")
        else:
            out += _device_problems(drv, cfg.path.parent)
            out += _hid_problems(drv)
    for rep in cfg.replays:
        why = readable.setdefault(rep.session, _recording_problem(rep.session))
        if why:
            out.append(f"replay {rep.performer}: {why}")
    out += _key_problems(cfg)
    out += [f"port in use: {why}" for ep in wiring(cfg).binds if (why := _port_problem(ep))]
    out += _expert_problems(cfg, {path for path, why in readable.items() if why})
    if why := _recording_exists(recording):
        out.append(why)
    if cfg.viewer is not None and cfg.viewer.mode == "headless" and not cfg.viewer.snapshot.parent.is_dir():
        out.append(f"viewer: the folder of snapshot '{cfg.viewer.snapshot}' does not exist")
    return out


def _feed_problem(cfg: SessionConfig) -> str | None:
    """Why nothing would feed the engine (None: a driver or replay does)."""
    if cfg.drivers or cfg.replays:
        return None
    return f"{cfg.path} names no [[drivers]] nor [[replays]]: nothing would feed the engine"


def _recording_exists(recording: Path | None) -> str | None:
    """Why ``recording`` cannot be this run's session file: it, or a segment of it, exists (a new
    run would become a segment of that old session)."""
    if recording is None:
        return None
    stem, suffix = recording.stem, recording.suffix
    later = sorted(p for p in recording.parent.glob(f"{glob.escape(stem)}.*{glob.escape(suffix)}")
                   if p.name[len(stem) + 1:len(p.name) - len(suffix)].isdigit())
    found = [recording] if recording.exists() else later
    if not found:
        return None
    return (f"recorder: '{found[0]}' already exists (sessions are never overwritten); choose another "
            "[recorder] output, put {time} in it, or pass --record FILE")


def _registered(kind: str, registry: dict[str, str], what: str, performer: str) -> list[str]:
    import difflib

    if kind in registry:
        return []
    close = difflib.get_close_matches(kind, sorted(registry), n=1)
    hint = f"did you mean '{close[0]}'?" if close else f"use one of {', '.join(registry)}"
    return [f"{what} for {performer}: unknown kind '{kind}'; {hint}"]


def _recording_problem(path: Path) -> str | None:
    """Why ``path`` is not a readable recording (None: it is)."""
    from ..io import READERS, load_motion
    from ..io.session import SUFFIX, SessionReader

    if not path.exists():
        return f"recording '{path}' does not exist; check the path (relative to the config file)"
    if not os.access(path, os.R_OK):
        return f"recording '{path}' is not readable (permissions)"
    try:
        if path.suffix == SUFFIX:
            SessionReader.open(path)
        elif path.is_file() and path.suffix.lower() in READERS:
            load_motion(path)
    except CoachLiveError as exc:
        return str(exc)
    return None


def _device_problems(drv: DriverSpec, folder: Path) -> list[str]:
    """Device paths (DEVICE_OPTIONS of the driver's kind; relative ones from the config's ``folder``)
    that are not there."""
    out = []
    options = DEVICE_OPTIONS.get(drv.kind, {})
    for option, value in zip(drv.args, drv.args[1:]):
        if option in options:
            device = options[option](value)
            if not (folder / device).exists():
                out.append(f"driver for {drv.performer}: device '{device}' ({option} {value}) is not present; "
                           "plug it in, or fix the path")
    return out


def _hid_problems(drv: DriverSpec) -> list[str]:
    """A Joy-Con or DualSense driver without ``--device`` (a simulator's socket) needs its controller
    present (with ``--serial S``: that one)."""
    import importlib

    if drv.kind not in HID_PROTOCOLS or "--device" in drv.args:
        return []
    from drivers.hid_transport import enumerate_devices

    protocol = importlib.import_module(HID_PROTOCOLS[drv.kind])
    serial = dict(zip(drv.args, drv.args[1:])).get("--serial")
    try:
        found = enumerate_devices(protocol.VENDOR_ID, protocol.PRODUCT_IDS)
    except CoachLiveError as exc:
        return [f"driver for {drv.performer}: {exc}"]
    if not any(serial is None or d.get("serial_number") == serial for d in found):
        which = f" with serial {serial}" if serial else ""
        return [f"driver for {drv.performer}: no {drv.kind} HID device{which} is present; pair or plug it in, "
                "or give --device tcp://127.0.0.1:PORT of its simulator"]
    return []


def _key_problems(cfg: SessionConfig) -> list[str]:
    from ..runtime.security import check_bind, check_connect

    out = []
    keys = {}
    for role, load in (("server", cfg.server_keys), ("client", cfg.client_keys)):
        try:
            keys[role] = load()
        except CoachLiveError as exc:
            out.append(f"keys: {exc}")
    if out:
        return out
    w = wiring(cfg)
    for ep in w.binds:
        try:
            check_bind(ep, keys["server"])
            check_connect(ep, keys["client"])
        except CoachLiveError as exc:
            out.append(f"keys: {exc}")
    return out


def _port_problem(endpoint: str) -> str | None:
    """Why ``endpoint`` (tcp://HOST:PORT) cannot be bound now (None: it can, or it is not TCP)."""
    parts = urlsplit(endpoint)
    if parts.scheme != "tcp":
        return None
    host = "0.0.0.0" if parts.hostname in ("*", None) else parts.hostname
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # as ZeroMQ binds: a closed socket's TIME_WAIT is no user
        try:
            s.bind((host, parts.port or 0))
        except OSError as exc:
            return f"{endpoint}: {exc.strerror}; stop what listens there, or change [endpoints]"
    return None


def _expert_problems(cfg: SessionConfig, unreadable: set[Path]) -> list[str]:
    """The experts that cannot be loaded; one that is a recording in ``unreadable`` was named already."""
    from ..engine.expert import resolve_expert

    out = []
    specs = {spec for spec in [cfg.expert, *cfg.performers.values()] if spec}
    for spec in sorted(spec for spec in specs if cfg.path.parent / spec not in unreadable):
        try:
            resolve_expert(spec)
        except CoachLiveError as exc:
            out.append(f"expert '{spec}': {exc}")
    if cfg.expert is None:
        for pid in [d.performer for d in cfg.drivers] + [r.performer for r in cfg.replays]:
            if pid not in cfg.performers:
                out.append(f"performer {pid} has no expert; set [engine] expert or [performers.{pid}] expert")
    return out


# ---------------------------------------------------------------------- the status table


class StatusBoard:
    """The live status table, from the engine's output: ``status/engine``, relayed driver status,
    repetition events.  On a terminal it is redrawn in place; elsewhere it writes one line per change."""

    def __init__(self, endpoint: str, keys: object, sup: Supervisor, performers: list[str], *,
                 tty: bool, out: Callable[[str], None] = lambda line: print(line, flush=True)) -> None:
        from ..runtime.bus import Subscriber

        self.sub = Subscriber(endpoint, ("status/", "event/"), keys=keys)
        self.sup, self.tty, self.out = sup, tty, out
        self.performers = list(performers)
        self.engines: dict[str, dict] = {}   #: process name (engine, engine-a, ...) → its last status
        self.drivers: dict[str, dict] = {}
        self.reps: dict[str, int] = {}
        self.scores: dict[str, float | None] = {}
        self.events: list[str] = []
        self._next_draw = 0.0

    def note(self, line: str) -> None:
        """A line from the supervisor: printed now, or (terminal) kept under the table."""
        if self.tty:
            self.events = [*self.events[-7:], line]
        else:
            self.out(line)

    def pump(self, seconds: float) -> None:
        """Take in what arrives within ``seconds``."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            msg = self.sub.recv(left)
            if msg is None:
                return
            if msg.kind == "status" and wire.is_engine_process(msg.name) and isinstance(msg.body, dict):
                self.engines[msg.name] = msg.body
            elif msg.kind == "status" and isinstance(msg.body, dict) and isinstance(msg.body.get("performer"), str):
                self.drivers[msg.body["performer"]] = msg.body
            elif msg.kind == "event":
                self._event(msg.body)

    def _event(self, ev) -> None:
        pid = ev.performer_id
        if pid not in self.performers:
            self.performers.append(pid)
        self.reps[pid] = ev.rep_id
        if ev.kind == "end":
            self.scores[pid] = ev.score
            self.note(f"{pid}: repetition {ev.rep_id} ended, score {_num(ev.score, '.1f')}")

    def draw(self) -> None:
        """Redraw the table (terminal) at most every REFRESH_S."""
        if not self.tty or time.monotonic() < self._next_draw:
            return
        self._next_draw = time.monotonic() + REFRESH_S
        self.out("\x1b[H\x1b[2J" + "\n".join([*self.table(), "", *self.events]))

    def table(self) -> list[str]:
        rows = [f"{'process':<14} {'state':<11} {'restarts':>8} {'rate/s':>8} {'dropped':>8} {'latency ms':>12}"]
        for child in self.sup.children:
            rate, dropped, latency = self._numbers(child.name, child.spec.role)
            rows.append(f"{child.name:<14} {child.state:<11} {child.restarts:>8} {rate:>8} {dropped:>8} {latency:>12}")
        for name in sorted(set(self.engines) - {child.name for child in self.sup.children}):
            rate, dropped, latency = self._numbers(name, "engine")     # an engine on another host
            rows.append(f"{name:<14} {'remote':<11} {'-':>8} {rate:>8} {dropped:>8} {latency:>12}")
        rows += ["", f"{'performer':<14} {'expert':<28} {'repetition':>10} {'last score':>10}"]
        perfs = {pid: info for e in self.engines.values() if isinstance(e.get("performers"), dict)
                 for pid, info in e["performers"].items()}
        for pid in self.performers:
            expert = perfs.get(pid, {}).get("expert", "") if isinstance(perfs.get(pid), dict) else ""
            rows.append(f"{pid:<14} {_expert_label(expert):<28} {self.reps.get(pid, '-')!s:>10} "
                        f"{_num(self.scores.get(pid), '.1f'):>10}")
        return rows

    def _numbers(self, name: str, role: str) -> tuple[str, str, str]:
        if role == "engine":
            e = self.engines.get(name, {})
            return (_num(e.get("fps"), ".1f"), _num(e.get("dropped"), "d"),
                    f"{_num(e.get('latency_p50_ms'), '.1f')}/{_num(e.get('latency_p99_ms'), '.1f')}")
        if role.startswith("driver"):
            d = self.drivers.get(name.removeprefix("driver-"), {})
            lost = d.get("lost", 0) + d.get("malformed", 0) if d else None
            return _num(d.get("fps"), ".1f"), _num(lost, "d"), "-"
        return "-", "-", "-"

    def close(self) -> None:
        self.sub.close()


def _expert_label(expert: object) -> str:
    """An expert as the table shows it: a file by its stem (``/data/takes/serve.npz`` → ``serve``),
    a stored expert by its name; at most 28 characters."""
    from ..io import READERS

    text = str(expert)
    path = Path(text)
    return (path.stem if path.suffix.lower() in READERS else text)[:28]   # .npz among them


def _num(value: object, fmt: str) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "-"
    return format(int(value) if fmt == "d" else float(value), fmt)


# ---------------------------------------------------------------------- the command


def find_config(text: str) -> Path:
    """``CONFIG``: a file, else the name of a shipped one (``three_athletes`` finds
    ``configs/sessions/three_athletes.toml`` of this installation)."""
    from ..paths import configs_dir

    path = Path(text)
    if path.exists() or path.parent != Path("."):
        return path
    shipped = configs_dir() / "sessions" / (text if text.endswith(".toml") else f"{text}.toml")
    return shipped if shipped.exists() else path


def run(args: argparse.Namespace) -> int:
    if args.seconds is not None and not args.seconds > 0:
        raise CoachLiveError(f"--seconds {args.seconds} must be positive")
    if args.restarts < 1 or not args.window > 0:
        raise CoachLiveError(f"--restarts {args.restarts} and --window {args.window} must be positive")
    cfg = load_session_config(find_config(args.config))
    if args.free_ports:
        with_free_ports(cfg)
    recording = recording_path(cfg, args.record)
    window = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    stages = plan(cfg, recording, window=window)
    if args.check:
        return _check(cfg, stages, recording, window)
    for why in (_feed_problem(cfg), _recording_exists(recording)):
        if why:
            raise CoachLiveError(why)
    if cfg.viewer is not None and cfg.viewer.mode == "window" and not window:
        print("no display found: the viewer window is not started", flush=True)
    if recording is not None:
        recording.parent.mkdir(parents=True, exist_ok=True)
    with raise_on_signals():
        return _supervise(cfg, stages, args)


def _check(cfg: SessionConfig, stages: list[list[ProcessSpec]], recording: Path | None, window: bool) -> int:
    found = problems(cfg, recording)
    specs = [spec for stage in stages for spec in stage]
    print(f"session '{cfg.name or cfg.path}': {len(specs)} processes, in this order:")
    for spec in specs:
        print(f"  {spec.name:<12} {_shown(spec.argv(1))}")
    for engine in (e for e in cfg.engines if e.remote):
        print(f"  {engine.process:<12} on its own host (remote): coach-live engine --config {cfg.path.name} "
              f"--engine {engine.name}")
    if cfg.viewer is not None and cfg.viewer.mode == "window" and not window:
        print("  (no display here: the viewer window would not start)")
    for line in found:
        print(line, file=sys.stderr)
    if found:
        return 2
    print("check passed")
    return 0


def _supervise(cfg: SessionConfig, stages: list[list[ProcessSpec]], args: argparse.Namespace) -> int:
    """Start ``stages``, show the table, and stop everything when the session ends."""
    board: StatusBoard | None = None
    sup = Supervisor(Path(args.logs), policy=RestartPolicy(max_failures=args.restarts, window_s=args.window),
                     report=lambda line: board.note(line) if board else print(line, flush=True))
    reason, error = "could not start", None
    try:
        board = StatusBoard(wiring(cfg).subscribe, cfg.client_keys(), sup,
                            [d.performer for d in cfg.drivers] + [r.performer for r in cfg.replays],
                            tty=sys.stdout.isatty())
        sup.start_all(stages)
        board.note(f"session running ({len(sup.children)} processes): Ctrl-C stops it")
        t0 = time.monotonic()
        while True:
            error = sup.poll()
            if error is not None and error.endswith(" ended"):   # the viewer window was closed
                reason, error = error, None
                break
            if error is not None:
                reason = error
                break
            if args.seconds is not None and time.monotonic() - t0 >= args.seconds:
                reason = f"{args.seconds:g} s are over"
                break
            board.pump(0.1)
            board.draw()
    except KeyboardInterrupt:
        reason = "interrupted"
    finally:
        stopped = sup.stop()
        if board is not None:
            board.close()
        print(f"session stopped ({reason}): "
              + ", ".join(f"{c['name']} ({c['returncode']}, {c['restarts']} restarts)" for c in stopped), flush=True)
    if error is not None:
        raise CoachLiveError(error)
    return 130 if reason == "interrupted" else 0
