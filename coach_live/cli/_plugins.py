"""Shared plumbing for ``drive`` and ``simulate``: sub-subcommands from a name → module registry."""

from __future__ import annotations

import argparse
import importlib
import importlib.util

from ..errors import CoachLiveError


def add_registry(parser: argparse.ArgumentParser, registry: dict[str, str], what: str) -> None:
    sub = parser.add_subparsers(dest="kind", metavar="KIND")
    for name, module in registry.items():
        if importlib.util.find_spec(module) is None:
            continue
        try:
            mod = importlib.import_module(module)
            problem = None if hasattr(mod, "add_arguments") else "the module defines no add_arguments"
        except ImportError as exc:  # a device library is missing: say so when the command is used
            problem = str(exc)
        if problem is not None:
            p = sub.add_parser(name, help=f"{what} '{name}' (unavailable: {problem})")
            p.set_defaults(_plugin=None, _unavailable=problem)
            continue
        p = sub.add_parser(name, help=(mod.__doc__ or name).strip().splitlines()[0])
        mod.add_arguments(p)
        p.set_defaults(_plugin=module)


def run_registry(args: argparse.Namespace, what: str) -> int:
    if not getattr(args, "kind", None):
        raise CoachLiveError(f"name a {what}, e.g. 'coach-live {what} natnet --help'")
    if args._plugin is None:
        raise CoachLiveError(f"{what} '{args.kind}' is unavailable here: {args._unavailable}")
    return int(importlib.import_module(args._plugin).run(args) or 0)
