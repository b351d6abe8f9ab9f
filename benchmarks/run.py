"""Run every benchmarks/bench_*.py's main(), or the ones named.

    python -m benchmarks.run            # all
    python -m benchmarks.run classify   # benchmarks/bench_classify.py only
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def available() -> list[str]:
    return sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))


def main(argv: list[str] | None = None) -> int:
    names = available()
    parser = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.splitlines()[0])
    parser.add_argument("name", nargs="*", help=f"benchmarks to run (default all: {', '.join(names)})")
    args = parser.parse_args(argv)
    unknown = [n for n in args.name if n.removeprefix("bench_") not in names]
    if unknown:
        parser.error(f"no benchmark named {', '.join(unknown)} (have: {', '.join(names)})")
    chosen = [n.removeprefix("bench_") for n in args.name] or names
    if str(HERE.parent) not in sys.path:
        sys.path.insert(0, str(HERE.parent))
    for name in chosen:
        print(f"== bench_{name}", flush=True)
        start = time.perf_counter()
        importlib.import_module(f"benchmarks.bench_{name}").main()
        print(f"== bench_{name} done in {time.perf_counter() - start:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
