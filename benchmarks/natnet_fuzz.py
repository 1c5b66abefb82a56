"""NatNet decoder fuzz: 100,000 mutated and random packets, no exception but DecodeError.

    python benchmarks/natnet_fuzz.py [--count N] [--seed S] [--json PATH]

Mutations start from the real Motive captures and from rich frames/MODELDEFs of every bitstream
2.5–4.2 (see ``tests/_natnet_util.py``).  Exit code 1 if any other exception escapes.
``python benchmarks/fuzz.py --target natnet`` feeds the same packets (one child process, crash
containment, memory) beside the other targets; this script adds counts per message id.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _natnet_util import fuzz_packets  # noqa: E402

from coach_live.errors import DecodeError  # noqa: E402
from drivers.natnet import protocol as P  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--quick", action="store_true", help="10,000 packets")
    args = ap.parse_args(argv)
    count = 10_000 if args.quick else args.count
    decoded = errors = 0
    escaped: list[str] = []
    by_id: dict[int, int] = {}
    t0 = time.perf_counter()
    for pkt, version in fuzz_packets(count, seed=args.seed):
        try:
            m = P.decode(pkt, version)
            decoded += 1
            by_id[m.msg_id] = by_id.get(m.msg_id, 0) + 1
        except DecodeError:
            errors += 1
        except Exception:  # noqa: BLE001 - this is what the fuzzer hunts for
            escaped.append(f"{pkt.hex()} v{version}: {traceback.format_exc(limit=3)}")
    dt = time.perf_counter() - t0
    result = {"packets": count, "decoded": decoded, "decode_errors": errors, "other_exceptions": len(escaped),
              "decoded_by_message_id": {str(k): v for k, v in sorted(by_id.items())},
              "packets_per_s": round(count / dt)}
    print(json.dumps(result, indent=2))
    for e in escaped[:5]:
        print(e, file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 1 if escaped else 0


if __name__ == "__main__":
    sys.exit(main())
