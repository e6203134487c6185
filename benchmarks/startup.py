"""Start-up with the compilation cache: `tmnet generate` in fresh processes on a trained run; writes JSON.

    python benchmarks/startup.py --workdir RUN [--num 1] [--json startup.json]

Three processes, one after the other, each `tmnet --compile-cache ... generate --workdir RUN --num N`
into a folder of its own: without the cache (`off`), then twice with a new, empty cache folder (the
first fills it, the second loads its programs). Wall time of each whole process (interpreter start,
imports, loading the run, compiling or loading, sampling, writing), the ratio of the first cached
process to the second, and what the cache holds afterwards. The three outputs must be identical,
byte for byte. Not a test: it reports, it does not assert a speed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_generate(workdir: Path, out: Path, num: int, cache: str) -> float:
    """Wall seconds of one `tmnet generate` process with --compile-cache `cache`."""
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "TMNET_COMPILE_CACHE")}
    command = [sys.executable, "-m", "tmnet_jax.cli", "--compile-cache", cache, "generate"]
    command += ["--workdir", str(workdir), "--num", str(num), "--seed", "0", "--out", str(out), "--quiet"]
    start = time.perf_counter()
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"tmnet generate failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    return seconds


def same_files(a: Path, b: Path) -> bool:
    """Whether two result folders hold the same files with the same bytes (summary.json's timings aside)."""
    names = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "summary.json")
    other = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.name != "summary.json")
    return names == other and all((a / n).read_bytes() == (b / n).read_bytes() for n in names)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, required=True, help="a trained run (e.g. demo_out/run)")
    parser.add_argument("--num", type=int, default=1, help="shapes per process (default 1)")
    parser.add_argument("--json", type=Path, help="write the record here as well")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = tmp / "xla"
        plain = run_generate(args.workdir, tmp / "off", args.num, "off")
        first = run_generate(args.workdir, tmp / "first", args.num, str(cache))
        entries = sorted(cache.glob("*-cache"))
        second = run_generate(args.workdir, tmp / "second", args.num, str(cache))
        record = {
            "benchmark": "startup",
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "workdir": str(args.workdir),
            "num": args.num,
            "no_cache_s": round(plain, 2),
            "first_process_s": round(first, 2),
            "second_process_s": round(second, 2),
            "first_over_second": round(first / second, 2),
            "cache_entries": len(entries),
            "cache_bytes": sum(p.stat().st_size for p in entries),
            "new_entries_in_second": len(sorted(cache.glob("*-cache"))) - len(entries),
            "outputs_identical": same_files(tmp / "off", tmp / "first") and same_files(tmp / "first", tmp / "second"),
        }
    text = json.dumps(record, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
