"""``coach-live drive KIND``: run a device driver that publishes joint-centre frames."""

from __future__ import annotations

import argparse

from drivers import DRIVERS

from ._plugins import add_registry, run_registry


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_registry(parser, DRIVERS, "driver")


def run(args: argparse.Namespace) -> int:
    from ..runtime.bus import defer_io_threads

    defer_io_threads()  # a driver only publishes: its sends must not hand its core to ZeroMQ's I/O thread
    return run_registry(args, "drive")
