"""``coach-live simulate KIND``: run a device simulator fed from a recording."""

from __future__ import annotations

import argparse

from simulators import SIMULATORS

from ._plugins import add_registry, run_registry


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_registry(parser, SIMULATORS, "simulator")


def run(args: argparse.Namespace) -> int:
    return run_registry(args, "simulate")
