"""`make bench`: run every benchmark module bench/bench_*.py (each has ``main()``), one
process each so a failing benchmark does not hide the others. Each writes CSV + PNG into
results/bench/; this prints a summary and exits non-zero if any benchmark failed."""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench")
    ap.add_argument("--out", default="results/bench", help="output folder (CSV + PNG)")
    ap.add_argument("names", nargs="*", help="benchmarks to run (default: all), e.g. physics")
    args = ap.parse_args(argv)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    here = Path(__file__).parent
    modules = sorted(p.stem for p in here.glob("bench_*.py"))
    if args.names:
        modules = [m for m in modules if m.removeprefix("bench_") in args.names]
    summary = []
    for mod in modules:
        print(f"=== {mod} ===", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call(
            [sys.executable, "-c", f"import sys; from bench.{mod} import main; sys.exit(main() or 0)"], cwd=here.parent
        )
        summary.append((mod, rc, time.perf_counter() - t0))
    print("\nbenchmark            status   wall [s]")
    for mod, rc, dt in summary:
        print(f"{mod:20s} {'ok' if rc == 0 else f'FAIL({rc})':8s} {dt:8.1f}")
    print(f"outputs in {args.out}/")
    return 0 if all(rc == 0 for _, rc, _ in summary) else 1


if __name__ == "__main__":
    sys.exit(main())
