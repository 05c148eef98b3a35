"""Compile every dpm kernel into Numba's on-disk cache, so that later runs (and test workers
running side by side) load them instead of each compiling its own.

    python -m dpm.warmup            # make test and make test-long run it; a no-op when all is cached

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
from dpm._numba_cache import needs_compile
from dpm.scene import load_scene, scene_directory

#: collision model -> a small shipped scene that runs it
WARM_SCENES = {"none": "settling_box", "mppic": "channel_section", "dem_hertz": "annulus_small"}


def main() -> int:
    todo = {model: scene for model, scene in WARM_SCENES.items() if needs_compile(model)}
    if not todo:
        return 0
    print(f"setup: compiling the dpm kernels for {', '.join(todo)}, once (about 1.5 min on 2 cores)", flush=True)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for scene in todo.values():
            path = scene_directory() / f"{scene}.toml"
            two_steps = 2 * load_scene(path)["time"]["dt"]
            with contextlib.redirect_stdout(io.StringIO()):     # the run's list of written files
                status = cli.main(["run", str(path), "--end", repr(two_steps), "--quiet",
                                   "--out", str(Path(tmp) / scene)])
            if status:
                return status
    print(f"setup: dpm kernels compiled in {time.perf_counter() - start:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
