"""Compile every dpm kernel into Numba's on-disk cache, so that later runs (and test workers
running side by side) load them instead of each compiling its own.

    python -m dpm.warmup            # make setup and make test run it; a no-op when all is cached

Runs two steps of one small shipped scene per collision model, in a temporary folder.
"""
from __future__ import annotations

import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

from dpm import cli
from dpm._numba_cache import uncached

SCENES = Path(__file__).resolve().parent / "scenes"
#: collision model -> (small shipped scene that runs it, its time step in s)
WARM_SCENES = {"none": ("settling_box", 2.0e-3), "mppic": ("channel_section", 0.1), "dem_hertz": ("annulus_small", 2.0e-3)}


def main() -> int:
    package = Path(__file__).resolve().parent
    todo = {model: scene for model, scene in WARM_SCENES.items()
            if uncached(package, cli.KERNEL_MODULES + (() if model == "none" else (f"collisions/{model}",)))}
    if not todo:
        return 0
    print(f"setup: compiling the dpm kernels for {', '.join(todo)}, once (about 1.5 min on 2 cores)", flush=True)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for model, (scene, dt) in todo.items():
            with contextlib.redirect_stdout(io.StringIO()):     # the run's list of written files
                status = cli.main(["run", str(SCENES / f"{scene}.toml"), "--end", repr(2 * dt), "--quiet",
                                   "--out", str(Path(tmp) / scene)])
            if status:
                return status
    print(f"setup: dpm kernels compiled in {time.perf_counter() - start:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
