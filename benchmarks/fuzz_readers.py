"""Long fuzz run of the point-file readers: seeded truncations, bit flips and header lies.

    .venv/bin/python benchmarks/fuzz_readers.py [--cases 10000] [--seed 1] [--memory-mb 1024]

The formats, mutations and property are those of ``tests/test_io_fuzz.py`` (CI runs 300 cases of
seed 0). This prints the outcomes per format and mutation and exits 1 on any violation. The address
space is capped (RLIMIT_AS) at what the process maps after its imports plus ``--memory-mb``, so a
reader that allocates for a lying header dies of MemoryError, which is counted as a violation.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests/ is a package

from tests.test_io_fuzz import WRITERS, run_cases, write_originals  # noqa: E402  one home for cases and property

MUTATIONS = ("truncate", "flip", "lie")


def cap_address_space(extra_mb: int) -> None:
    """Limit this process's address space to what it maps now plus ``extra_mb`` MiB (Linux)."""
    status = Path("/proc/self/status").read_text()
    mapped_kb = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("VmSize:")))
    limit = (mapped_kb + extra_mb * 1024) * 1024
    resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))


def print_table(results: list[tuple[str, str, str]]) -> None:
    """Refused/read counts per format and mutation, and the violations per format."""
    counts = Counter((kind, mutation, outcome.split(":")[0]) for kind, mutation, outcome in results)
    print(f"{'format':<15}" + "".join(f"{m + ' refused/read':>22}" for m in MUTATIONS) + f"{'violations':>12}")
    for kind in WRITERS:
        cells = "".join(f"{counts[kind, m, 'refused']:>13}/{counts[kind, m, 'read']:<8}" for m in MUTATIONS)
        print(f"{kind:<15}{cells}{sum(counts[kind, m, 'violation'] for m in MUTATIONS):>12}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=10_000, help="mutated files to read (formats in turn)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the mutations (CI uses 0)")
    parser.add_argument("--memory-mb", type=int, default=1024, help="address space allowed beyond the imports")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        originals = write_originals(Path(tmp))  # imports Open3D and trimesh before the cap
        cap_address_space(args.memory_mb)
        results = run_cases(originals, Path(tmp), args.cases, args.seed)
    print_table(results)
    violations = [f"{kind} {mutation}: {outcome}" for kind, mutation, outcome in results if outcome.startswith("violation")]
    for line in violations[:20]:
        print(line)
    print(f"{len(results)} cases, seed {args.seed}: {len(violations)} violation(s)")
    return 1 if violations else 0


if __name__ == "__main__":
    sys.exit(main())
