"""Fuzz the file readers and the NatNet driver with mutated real inputs: no crash, no error but their own.

    python benchmarks/fuzz.py [--count N] [--seed S] [--json PATH] [--target c3d,trc,csv,natnet_driver]

``natnet_driver`` sends mutated NatNet sessions (SERVERINFO, MODELDEF, frames; see
``tests/_natnet_sessions.py``) to a real driver over loopback UDP; its "refused" is a
DecodeError escaping the driver (there should be none: the driver counts bad packets).

Each target's batch runs in a child process (this script with ``--child``), so a segfault or
abort kills the child, not the fuzzer: the parent counts it as a crash, notes the input, and
resumes the batch after it.  Per target the JSON holds ``inputs``, ``ok``, ``refused``,
``uncaught``, ``crashes``, ``contained`` (inputs whose native parser crashed or hung inside
its isolated worker and came back as a FormatError: the validator's misses), ``max_rss_mb``
(the child and its parser worker), ``slowest_ms`` and examples.  Targets are
``tests/_fuzz_util.py:TARGETS``; adding one there adds it here.  Exit code 1 on any crash or
uncaught exception.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _fuzz_util import TARGETS  # noqa: E402


def child(name: str, count: int, seed: int, start: int) -> None:
    """Run inputs ``start..count-1`` of one target; one JSON line per input on stdout."""
    target = TARGETS[name]
    for k, (label, data) in enumerate(target.inputs(count, seed)):
        if k < start:
            continue
        print(json.dumps({"k": k, "label": label}), flush=True)  # started: names the input if we die
        t0 = time.perf_counter()
        outcome, error = target.run(data)
        rss = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024
        print(json.dumps({"k": k, "outcome": outcome, "error": error, "ms": (time.perf_counter() - t0) * 1e3,
                          "rss_mb": rss}), flush=True)


def run_target(name: str, count: int, seed: int) -> dict:
    """The batch of one target in child processes, restarted after each crash."""
    res = {"inputs": count, "ok": 0, "refused": 0, "uncaught": 0, "crashes": 0, "contained": 0,
           "max_rss_mb": 0.0, "slowest_ms": 0.0, "examples": []}
    start = 0
    while start < count:
        proc = subprocess.run([sys.executable, __file__, "--child", name, "--count", str(count),
                               "--seed", str(seed), "--start", str(start)], capture_output=True, text=True)
        last = None
        for line in proc.stdout.splitlines():
            rec = json.loads(line)
            if "label" in rec:
                last = rec
                continue
            res[rec["outcome"]] += 1
            res["max_rss_mb"] = max(res["max_rss_mb"], round(rec["rss_mb"], 1))
            res["slowest_ms"] = max(res["slowest_ms"], round(rec["ms"], 1))
            if "parser crashed" in rec["error"] or "did not finish" in rec["error"]:
                res["contained"] += 1
                res["examples"].append(f"contained {last['label']}: {rec['error']}")
            if rec["outcome"] == "uncaught":
                res["examples"].append(f"uncaught {last['label']}: {rec['error']}")
            start = rec["k"] + 1
            last = None
        if proc.returncode != 0:
            res["crashes"] += 1
            res["examples"].append(f"crash (exit {proc.returncode}) at "
                                   f"{last['label'] if last else 'input ' + str(start)}")
            start += 1
    res["examples"] = res["examples"][:10]
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=1000, help="inputs per target")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--target", default=",".join(TARGETS), help=f"comma-separated, of {', '.join(TARGETS)}")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--start", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args.child, args.count, args.seed, args.start)
        return 0
    names = [t.strip() for t in args.target.split(",") if t.strip()]
    unknown = [t for t in names if t not in TARGETS]
    if unknown:
        ap.error(f"unknown target {', '.join(unknown)}; use {', '.join(TARGETS)}")
    result = {name: run_target(name, args.count, args.seed) for name in names}
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 1 if any(r["crashes"] or r["uncaught"] for r in result.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
