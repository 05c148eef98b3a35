"""Do the fast tests that draw random numbers pass for seeds other than their own?

Runs the unit tests of the modules that call ``numpy.random.default_rng`` (tests and the library
code they drive: sphere placement, scene injection) once with their own seeds and once for each
offset: loaded as a pytest plugin with RNG_OFFSET = k set, this module makes every integer seed s
given to ``default_rng`` into s + 1000 k, so every random configuration changes. (The MPPIC
isotropy model's Numba random stream is seeded by its own parameter and is not shifted.) Writes
benchmarks/seed_audit.md: the tests that were run and which failed at which offset.

    .venv/bin/python benchmarks/bench_seed_audit.py [--offsets 1-5]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
#: the test modules that draw random numbers (grep rng, seed, default_rng, random)
MODULES = [f"tests/{m}" for m in ("test_closure_export.py", "test_closure_fit.py", "test_dpm_coupling.py",
                                  "test_dpm_dem.py", "test_dpm_kernels.py", "test_dpm_mppic.py", "test_dpm_scene.py",
                                  "test_log_conformation.py", "test_meshes_spheres.py")] + ["benchmarks/peers/test_peers.py"]

if os.environ.get("RNG_OFFSET"):           # imported by pytest as a plugin: shift every integer seed
    _default_rng = np.random.default_rng
    _shift = 1000 * int(os.environ["RNG_OFFSET"])

    def _shifted(seed=None, *args, **kwargs):
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seed = int(seed) + _shift
        return _default_rng(seed, *args, **kwargs)

    np.random.default_rng = _shifted

    def pytest_runtest_logreport(report):
        if report.when == "call" or report.outcome == "failed":
            with open(os.environ["RNG_AUDIT_LOG"], "a") as fh:
                fh.write(json.dumps({"test": report.nodeid, "outcome": report.outcome}) + "\n")


def run(offset: int, log: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               RNG_OFFSET=str(offset), RNG_AUDIT_LOG=str(log))
    if offset == 0:
        env["RNG_OFFSET"] = "0"
    subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "unit", "-p", "bench_seed_audit", "-p", "no:cacheprovider",
                    *[str(REPO / m) for m in MODULES]], cwd=REPO, env=env, check=False)


def _offsets(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--offsets", type=_offsets, default=_offsets("1-5"))
    parser.add_argument("--report-only", action="store_true", help="from the logs of an earlier run")
    args = parser.parse_args(argv)
    work = HERE / "work" / "seed_audit"
    work.mkdir(parents=True, exist_ok=True)
    results = {}
    for offset in [0] + args.offsets:
        log = work / f"offset{offset}.jsonl"
        start = time.perf_counter()
        if not args.report_only:
            log.unlink(missing_ok=True)
            run(offset, log)
        elif not log.is_file():
            continue
        outcomes = [json.loads(line) for line in log.read_text().splitlines()] if log.is_file() else []
        wall = time.perf_counter() - start if not args.report_only else float("nan")
        results[offset] = ({o["test"]: o["outcome"] for o in outcomes}, wall)
    tests = sorted({t for r, _ in results.values() for t in r})
    failed = {t: [k for k, (r, _) in results.items() if r.get(t) == "failed"] for t in tests}
    lines = ["# Unit tests with their random seeds shifted", "",
             "Produced by `benchmarks/bench_seed_audit.py`: the `unit` tests of " +
             ", ".join(f"`{m}`" for m in MODULES) + " with every integer seed s given to "
             "`numpy.random.default_rng` (tests, sphere placement, scene injection) replaced by s + 1000 k.", "",
             "| offset k | tests run | passed | failed | wall s |", "|---|---|---|---|---|"]
    for k, (r, wall) in results.items():
        lines.append(f"| {k} | {len(r)} | {sum(v == 'passed' for v in r.values())} | "
                     f"{sum(v == 'failed' for v in r.values())} | {'-' if wall != wall else f'{wall:.0f}'} |")
    bad = {t: ks for t, ks in failed.items() if ks}
    lines += ["", "Failures: " + ("none." if not bad else ""), ""]
    # a test that fails with its own seeds (offset 0) fails for another reason than the seed
    lines += [f"- `{t}`: offsets {ks}" + (" (fails with its own seeds too: not a seed effect)" if 0 in ks else "")
              for t, ks in bad.items()]
    lines += ["", f"Machine: {platform.machine()}, {platform.node()}, CPython {platform.python_version()}, "
              f"numpy {np.__version__}; {time.strftime('%Y-%m-%d', time.gmtime())}.", ""]
    (HERE / "seed_audit.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
