"""Connect a driver to the bus: the one publishing loop every ``coach-live drive`` command uses.

A driver process announces its joint names (``hello/<performer>``) at the start, whenever they
change and again after each status (a subscriber that connected late, or an engine restarted
after the driver, would otherwise never learn them), publishes every frame on
``frame/<performer>``, its health on ``status/drive-<name>`` once a second (with its
``performer``), and ``end`` when it stops, so the engine can flush that performer's stream.

It also listens for operator commands (heading reset, recalibration): the engine publishes them
as ``command/<performer>`` on its output socket, which the driver process subscribes to
(``--commands``, default the session config's feedback endpoint, or its broker's back end;
``--no-commands`` turns it off).  The engine's control socket stays the one place commands come from, and a driver opens
no listening socket of its own: the subscriber connects, with the session's client keys and the
same loopback rule as every socket.  Connecting never waits for a peer, so a driver with no
engine streams on, and ZeroMQ reconnects (and subscribes again) when an engine restarts.  The
commands are served on the driver's reading thread (:class:`CommandInbox`, called by
:meth:`Driver.run` between reads), and the hello lists the ops the driver carries out.
"""

from __future__ import annotations

import argparse
import signal
import threading
from typing import TYPE_CHECKING, Callable, TypeVar

import zmq

from coach_live import wire
from coach_live.errors import ConfigError, DecodeError
from coach_live.runtime.bus import Publisher, Subscriber

from .base import Driver

if TYPE_CHECKING:
    from coach_live.runtime.security import CurveKeys

T = TypeVar("T")
#: Most commands served between two reads (a flood must not starve the frames).
_COMMANDS_PER_READ = 8
#: A command message is a small JSON object; anything larger is dropped by ZeroMQ unread.
COMMAND_MAX_BYTES = 64 * 1024


def add_publisher_arguments(parser: argparse.ArgumentParser, *, bind: bool = True) -> None:
    """The options every driver shares for where its frames go: ``--frames``, ``--config``
    (session config: endpoint and CurveZMQ keys), ``--commands`` / ``--no-commands`` (where
    operator commands come from) and, where the driver offers it, ``--bind``."""
    parser.add_argument("--frames", default=None, metavar="EP",
                        help="ZeroMQ endpoint to publish frame/<performer> on (default: the session config's, "
                             "else tcp://127.0.0.1:5560)")
    parser.add_argument("--config", metavar="SESSION.toml",
                        help="session config: frames endpoint and CurveZMQ keys ([security] keys_dir)")
    if bind:
        parser.add_argument("--bind", action="store_true", help="bind the frames endpoint instead of connecting")
    commands = parser.add_mutually_exclusive_group()
    commands.add_argument("--commands", default=None, metavar="EP",
                          help="the engine's output endpoint, where it forwards heading resets and "
                               "recalibrations for this performer (default: the session config's feedback "
                               "endpoint, else tcp://127.0.0.1:5561)")
    commands.add_argument("--no-commands", action="store_true",
                          help="do not listen for operator commands from the engine")


class DriverPublisher(Publisher):
    """A driver process's frames publisher, with the subscriber its operator commands arrive on
    (:attr:`commands`, None when it does not listen); closing it closes both."""

    def __init__(self, endpoint: str, *, bind: bool, keys: "CurveKeys | None", commands: str | None,
                 command_keys: "CurveKeys | None") -> None:
        super().__init__(endpoint, bind=bind, keys=keys)
        try:
            # no topic yet: publish_frames subscribes to its performer's commands
            self.commands = None if commands is None else Subscriber(commands, (), keys=command_keys,
                                                                     max_message_bytes=COMMAND_MAX_BYTES)
        except BaseException:
            super().close(0)
            raise

    def close(self, linger_ms: int = 500) -> None:
        if self.commands is not None:
            self.commands.close()
        super().close(linger_ms)


def open_frames_publisher(args: argparse.Namespace) -> DriverPublisher:
    """The publisher for ``--frames`` (default: the ``--config`` session's frames endpoint, or with
    ``[broker]`` enabled its broker's front end unless ``--bind``), with that session's CurveZMQ
    keys (server keys with ``--bind``), and its command subscriber (``--commands``, default the
    session's feedback endpoint or broker back end, with the client keys); refuses a non-loopback endpoint
    without keys.  Opened before the device is touched, so a bad endpoint or missing keys stop the
    driver first."""
    from coach_live.runtime.session_config import load_session_config

    cfg = load_session_config(getattr(args, "config", None))
    bind = bool(getattr(args, "bind", False))
    listen = not getattr(args, "no_commands", False)
    frames = args.frames or (cfg.endpoints["frames"] if bind else cfg.publish_at)
    commands = (getattr(args, "commands", None) or _engine_output(cfg.subscribe_at, frames, bind)) \
        if listen else None
    return DriverPublisher(frames, bind=bind, keys=cfg.server_keys() if bind else cfg.client_keys(),
                           commands=commands, command_keys=cfg.client_keys() if listen else None)


def _engine_output(feedback: str, frames: str, frames_bound: bool) -> str:
    """Where the engine's output is, seen from the driver: the session's feedback endpoint, whose
    host is the engine's own bind address in a lab config (``tcp://0.0.0.0:5561``); then the host
    the driver sends its frames to is the engine's, and the feedback port is taken there."""
    scheme, _, rest = feedback.partition("://")
    host, _, port = rest.rpartition(":")
    if scheme != "tcp" or host.strip("[]") not in ("*", "0.0.0.0", "::"):
        return feedback
    fscheme, _, frest = frames.partition("://")
    fhost = frest.rpartition(":")[0]
    if frames_bound or fscheme != "tcp" or fhost.strip("[]") in ("*", "0.0.0.0", "::", ""):
        raise ConfigError(f"the session's feedback endpoint {feedback} is the engine's bind address, not one to "
                          "connect to; give the engine's output with --commands tcp://ENGINE:PORT, or --no-commands")
    return f"tcp://{fhost}:{port}"


def open_with_publisher(args: argparse.Namespace, open_device: Callable[[], T]) -> "tuple[DriverPublisher, T]":
    """:func:`open_frames_publisher`, then ``open_device()``: a bad endpoint, config or missing
    keys stop the driver before the device is touched, and the publisher is closed again when
    opening the device fails."""
    pub = open_frames_publisher(args)
    try:
        return pub, open_device()
    except BaseException:
        pub.close()
        raise


class CommandInbox:
    """Serves ``command/<performer>`` messages to ``driver`` (:meth:`Driver.command`); called by
    :meth:`Driver.run` on the reading thread between reads.

    An undecodable message is counted as a driver error.  A recalibration that the driver carried
    out ends the performer's stream (``end`` on ``frame/<performer>``, in order with the frames):
    the engine then starts a new comparator, whose calibration window (the learner's size and
    placement) is taken from frames of the new calibration only.
    """

    def __init__(self, driver: Driver, pub: Publisher, subscriber: Subscriber, performer_id: str) -> None:
        self.driver, self.pub, self.performer_id = driver, pub, performer_id
        self.socket = subscriber.socket
        self.socket.setsockopt(zmq.SUBSCRIBE, wire.command_topic(performer_id))
        self.streaming = False  #: a frame went out since the stream (re)started: an end has something to end

    def __call__(self) -> bool:
        """Serve the commands waiting (at most a few); True when there were any."""
        served = 0
        while served < _COMMANDS_PER_READ and self.socket.get(zmq.EVENTS) & zmq.POLLIN:
            self._serve(self.socket.recv(zmq.NOBLOCK))
            served += 1
        return served > 0

    def _serve(self, data: bytes) -> None:
        try:
            msg = wire.decode(data)
        except DecodeError as exc:
            self.driver.note_error(f"undecodable command message: {exc}")
            return
        if msg.kind != "command":
            self.driver.note_error(f"unexpected {msg.kind} message on the command socket ('{msg.topic}')")
            return
        reply = self.driver.command(msg.body)
        if reply["ok"] and reply["op"] == "recalibrate" and self.streaming:
            self.pub.send_end(self.performer_id)
            self.streaming = False


def publish_frames(driver: Driver, pub: Publisher, performer_id: str,
                   stop: threading.Event | None = None) -> None:
    """Run ``driver`` until ``stop`` (or Ctrl-C, or SIGTERM when run in the main thread), publishing
    hello (before the first frame, when the joints change, and after every status, so a late
    subscriber learns it), frames, status and end on ``pub``, and serving operator commands when ``pub`` listens
    for them (a :class:`DriverPublisher` with a command subscriber).

    A frame solved with a new body calibration (an inertial driver's heading accepted after the
    provisional one, or a recalibration) first ends the stream, so the engine's comparator does
    not mix the two.  ``pub`` is closed at the end.  SIGTERM ends the loop like ``stop`` so that ``end`` still goes
    out and the engine flushes this performer's stream.
    """
    stop = stop or threading.Event()
    announced: list[tuple[str, ...]] = []
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set()) if in_main else None
    subscriber = pub.commands if isinstance(pub, DriverPublisher) else None
    inbox = None if subscriber is None else CommandInbox(driver, pub, subscriber, performer_id)
    hello = {} if inbox is None else {"commands": driver.command_ops()}

    calibration: list[int] = []   # the body calibration of the last frame sent

    def sink(frame) -> None:
        if not announced or announced[-1] != frame.joints:
            announced.append(frame.joints)
            pub.send_hello(performer_id, frame.joints, source=driver.source_kind, extra=hello)
        if calibration and frame.calibration != calibration[0] and (inbox is None or inbox.streaming):
            pub.send_end(performer_id)  # solved with a new body calibration: the engine starts afresh
        calibration[:] = [frame.calibration]
        if inbox is not None:
            inbox.streaming = True
        pub.send_frame(frame)

    def status(st: dict) -> None:
        pub.send_status(f"drive-{driver.name}", {**st, "performer": performer_id})
        if announced:  # again with every status: an engine or recorder that joined late learns it
            pub.send_hello(performer_id, announced[-1], source=driver.source_kind, extra=hello)

    try:
        driver.run(sink, status, stop, commands=inbox)
    except KeyboardInterrupt:
        stop.set()
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)
        if announced:
            pub.send_end(performer_id)
        pub.close()
