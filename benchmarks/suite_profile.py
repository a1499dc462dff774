"""Where the test suite's time goes: a pytest plugin that logs every test phase's duration, and
a report of the log (README, "Install and run the tests").

    PYTHONPATH=. python -m pytest -q -p benchmarks.suite_profile      # writes suite-profile.tsv
    python benchmarks/suite_profile.py suite-profile.tsv --top 30    # per file, slowest tests

``SUITE_PROFILE`` moves the log (default ``suite-profile.tsv`` in the working folder); under
pytest-xdist only the controller writes (it receives every worker's reports), so the log of a
``-n 2`` run holds every test once.
The report also counts the distinct closed-loop programs the run compiled: the ``jit_simulate``
entries of the on-disk compilation cache (``tests/conftest.py``; one per plant, controller,
solver, horizon and save interval), which is only the whole run's count when the cache started
empty (a clean clone).
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time
from pathlib import Path

LOG = os.environ.get("SUITE_PROFILE", "suite-profile.tsv")


def pytest_runtest_logreport(report) -> None:  # noqa: ANN001 (pytest's TestReport)
    """One line per phase (setup, call, teardown): time, test id, phase, seconds, outcome.
    Under pytest-xdist the controller receives every worker's reports, so only it writes."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return
    with open(LOG, "a") as f:
        f.write(f"{time.time():.1f}\t{report.nodeid}\t{report.when}\t{report.duration:.2f}\t"
                f"{report.outcome}\n")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--top", type=int, default=30, help="slowest tests listed")
    ap.add_argument("--cache", type=Path, default=Path(".jax_cache"),
                    help="the compilation cache the run used")  # fmt: skip
    a = ap.parse_args()
    per_test: dict[str, float] = collections.defaultdict(float)
    for line in a.log.read_text().splitlines():
        parts = line.split("\t")
        if len(parts) >= 5:
            per_test[parts[1]] += float(parts[3])
    per_file: dict[str, float] = collections.defaultdict(float)
    for nodeid, d in per_test.items():
        per_file[nodeid.split("::")[0]] += d
    print(f"{len(per_test)} tests, {sum(per_test.values()):.0f} s of test time in all "
          "(summed over the workers: the wall time is about this over the worker count)")
    for f, d in sorted(per_file.items(), key=lambda x: -x[1]):
        print(f"{d:8.1f}  {f}")
    print()
    for nodeid, d in sorted(per_test.items(), key=lambda x: -x[1])[:a.top]:
        print(f"{d:8.1f}  {nodeid}")
    if a.cache.is_dir():
        n = sum(1 for p in a.cache.iterdir() if p.name.startswith("jit_simulate-"))
        print(f"\n{n} distinct closed-loop programs (jit_simulate entries) in {a.cache}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
