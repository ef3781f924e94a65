"""One ``binpick plan`` call on a recorded frame: start-up vs planning, with a same-run ratio.

    python benchmarks/plan.py [--quick | --smoke]

A seeded 9-part flat ``rect`` scene is written with ``binpick scene``; then ``binpick plan
--frame DIR --json`` runs as a fresh process (what a real cell does once per pick), ``--repeats``
times. Figures (medians, seconds):
  call_s       wall time of the whole process, launch to exit
  startup_s    interpreter, imports and argument parsing until the command starts
  setup_s      Picker, grasp database (cached), robot model, state file
  plan_s       the planning round itself (perception, candidates, IK, feature, score)
  inproc_s     the same planning round in a warm in-process Picker (the same-run baseline)
Ratio: call_s / inproc_s (what the fresh process costs over planning in a long-lived one).
The grasp database is built (or read from the cache) before timing.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
SRC = Path(__file__).resolve().parents[1] / "src"

from _bench import emit, parser, size  # noqa: E402


def main() -> None:
    ap = parser(__doc__, quick="1 plan call", smoke="1 plan call, 1 in-process round")
    ap.add_argument("--repeats", type=int, default=None, help="plan calls (default 3, --quick/--smoke 1)")
    args = ap.parse_args()
    reps = args.repeats or size(args, 3, 1, 1)

    from binpick.config import Config, replace
    from binpick.grasping.database import load_or_build
    from binpick.io.frames import load_frame_dir
    from binpick.parts import get_part
    from binpick.picking import Picker
    from binpick.sim.snapshot import capture_scene

    cfg = Config()
    part = get_part("rect")
    load_or_build(part, cfg.hand, cfg.grasping)
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "frame"
        capture_scene(replace(cfg, seed=3), "rect", d, count=9)
        frame = load_frame_dir(d, cfg.bin)
        calls, docs = [], []
        for _ in range(reps):
            t = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "binpick", "plan", "--frame", str(d), "--json"],
                               capture_output=True, text=True, env=env, check=False)
            calls.append(time.perf_counter() - t)
            if r.returncode != 0:
                sys.exit(f"binpick plan failed: {r.stderr}")
            docs.append(json.loads(r.stdout.strip().splitlines()[-1]))
        with Picker.from_config(cfg, part) as picker:
            picker.plan(frame)  # warm-up (thread pool, caches)
            inproc = []
            for _ in range(max(reps, size(args, 3, 3, 1))):
                picker.reset()
                t = time.perf_counter()
                picker.plan(frame)
                inproc.append(time.perf_counter() - t)

    def med(key: str) -> float:
        return statistics.median(doc["timings"][key] for doc in docs)

    res = {"call_s": round(statistics.median(calls), 3), "startup_s": round(med("startup_s"), 3),
           "setup_s": round(med("setup_s"), 3), "plan_s": round(med("plan_s"), 3),
           "inproc_s": round(statistics.median(inproc), 3), "repeats": reps}
    res["exit_s"] = round(res["call_s"] - res["startup_s"] - res["setup_s"] - res["plan_s"], 3)
    res["ratio_call_over_inproc"] = round(res["call_s"] / res["inproc_s"], 2)
    print(f"binpick plan, one call: {res['call_s']:.2f} s = start-up {res['startup_s']:.2f} s + set-up "
          f"{res['setup_s']:.2f} s + planning {res['plan_s']:.2f} s + output/exit {res['exit_s']:.2f} s")
    print(f"in-process planning round (warm Picker): {res['inproc_s']:.2f} s; "
          f"ratio call / in-process {res['ratio_call_over_inproc']:.1f}x")
    emit(res, args, sort_keys=True)


if __name__ == "__main__":
    main()
