"""CPU per ``heightfield_3d.png`` as a sweep draws them: the kept figure with its frames reused
(``kept_figures.Frame``) against the same figure drawn whole every time, alternately, one process.

    python benchmarks/bench_figures.py [--runs 30]

Two cases: the paper's 8x8 problem (a fixed target beside outputs that start flat and go below
it, two panels) and 64x64 random-walk surfaces (one panel). Prints CPU milliseconds per figure
(minimum and median) and how many frames were drawn.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=30)
    a = ap.parse_args()

    import numpy as np

    from pipelines import kept_figures, plotting

    rng = np.random.default_rng(0)
    target = rng.random((8, 8))
    cases = {
        "8x8, target beside output": ([target - rng.uniform(0.4, 0.9) * rng.random((8, 8)) for _ in range(a.runs)], target),
        "64x64 random walk, one panel": ([0.05 * rng.normal(size=(64, 64)).cumsum(0) for _ in range(a.runs)], None),
    }
    print("| case | frames reused: min / median (ms CPU) | drawn whole: min / median (ms CPU) | frames drawn |")
    print("|---|---:|---:|---:|")
    for name, (fields, ref) in cases.items():
        key = ("3d", 1 if ref is None else 2, "")
        plotting.write_heightfield_3d_png(os.devnull, fields[0], reference=ref)  # the layout exists
        frame = kept_figures._KEPT[key].frame
        times = {"reused": [], "whole": []}
        reused_drawn = 0
        for i, h in enumerate(fields):
            for mode in (("reused", "whole") if i % 2 == 0 else ("whole", "reused")):
                kept = frame._frames.copy()
                if mode == "whole":
                    frame._frames.clear()  # as if no frame were kept: the figure drawn whole
                before = frame.frames_drawn
                t = time.process_time()
                plotting.write_heightfield_3d_png(os.devnull, h, reference=ref)
                times[mode].append(time.process_time() - t)
                if mode == "whole":
                    frame._frames = kept  # the reused mode's frames, as they were
                else:
                    reused_drawn += frame.frames_drawn - before
        ms = {k: (1e3 * min(v), 1e3 * statistics.median(v)) for k, v in times.items()}
        print(f"| {name} | {ms['reused'][0]:.0f} / {ms['reused'][1]:.0f} | {ms['whole'][0]:.0f} / {ms['whole'][1]:.0f} "
              f"| {reused_drawn} of {len(fields)} |")


if __name__ == "__main__":
    main()
