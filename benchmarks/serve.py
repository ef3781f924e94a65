"""binpick serve under load, on 127.0.0.1 only: planning latency against the in-process plan time,
throughput with 1, 2 and 4 cells, errors, and memory after 1,000 requests against 100.

1. One simulated cell clears a seeded bin through the API alone (frames from the simulated
   sensor, outcomes from physics, the client's loop of tests/serve/test_api.py). The same frames
   are then planned by an in-process Picker in this run: ``overhead_p50`` is the API's plan
   latency (request to answer, as the client sees it) over the in-process ``Picker.plan`` time.
2. N = 1, 2, 4 cells at once each replay that pick sequence (frames posted, plan, the recorded
   outcome reported): ``plans_per_s`` per N and the latency under load.
3. Light requests (GET a cell, the list, /metrics, an unknown id): the server's resident memory
   after 100 and after 1,000 of them.

Prints the figures, then one JSON object as the last line. ``--quick``: 3 parts in the bin;
``--smoke``: 2 parts, 1 pick, 1 cell.
"""

from __future__ import annotations

import io
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("MUJOCO_GL", "egl")

import httpx  # noqa: E402
import psutil  # noqa: E402

from _bench import parser, size  # noqa: E402
from binpick.config import Config, replace  # noqa: E402
from binpick.io.frames import camera_doc  # noqa: E402
from binpick.types import GraspCommand  # noqa: E402

TOKEN = "benchmark-token-" + "0" * 24


def _upload(frame) -> dict:
    buf = io.BytesIO()
    np.save(buf, np.asarray(frame.depth, dtype=np.float32))
    return {"depth": ("depth.npy", buf.getvalue()),
            "camera": ("camera.json", json.dumps(camera_doc(frame)).encode())}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Errors:
    def __init__(self) -> None:
        self.n, self.lock, self.what = 0, threading.Lock(), []

    def check(self, r: httpx.Response, want: int = 200) -> httpx.Response:
        if r.status_code != want:
            with self.lock:
                self.n += 1
                self.what.append(f"{r.request.method} {r.request.url.path}: {r.status_code} {r.text[:200]}")
        return r


def clear_bin(base: str, cfg: Config, errors: Errors, max_picks: int) -> tuple[list, list[float]]:
    """Phase 1: one cell clears the seeded bin; returns the steps [(frames, outcome)] and latencies."""
    from binpick.sim.world import SimWorld

    steps: list[tuple[list, dict | None]] = []
    lat: list[float] = []
    with httpx.Client(base_url=base, timeout=300, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        cid = errors.check(c.post("/cells", json={"policy": "naive"}), 201).json()["id"]
        with SimWorld.build(cfg, "rect") as world:
            for _ in range(max_picks):
                if not world.truth.present():
                    break
                world.robot.park()
                frames = []
                while True:
                    pose = c.get(f"/cells/{cid}").json()["next_view"]
                    T = world.robot.move_sensor(np.asarray(pose["T_world_cam"]))
                    if T is None:
                        break
                    frames.append(world.sensor.capture(T))
                    errors.check(c.post(f"/cells/{cid}/frames", files=_upload(frames[-1])))
                    t0 = time.perf_counter()
                    doc = errors.check(c.post(f"/cells/{cid}/plan")).json()
                    lat.append(time.perf_counter() - t0)
                    if doc["action"] != "capture":
                        break
                if not frames or doc["action"] != "execute":
                    steps.append((frames, None))
                    break
                g = doc["grasp"]
                out = world.robot.execute(GraspCommand(np.asarray(g["T_world_tcp"]), g["opening"],
                                                       g["approach_distance"]))
                outcome = {"success": bool(out.success), "valid": bool(out.valid), "reason": out.reason}
                errors.check(c.post(f"/cells/{cid}/outcome", json=outcome))
                steps.append((frames, outcome))
        c.delete(f"/cells/{cid}")
    return steps, lat


def in_process(cfg: Config, steps: list) -> list[float]:
    """The same frames through an in-process Picker: Picker.plan seconds per frame."""
    from binpick.parts import get_part
    from binpick.picking import Picker

    out = []
    with Picker.from_config(cfg, get_part("rect")) as picker:
        for frames, _ in steps:
            for f in frames:
                t0 = time.perf_counter()
                picker.plan(f)
                out.append(time.perf_counter() - t0)
                picker.captures += 1
            picker.begin_pick()
    return out


def replay(base: str, steps: list, errors: Errors, lat: list[float], lock: threading.Lock,
           ready: threading.Barrier) -> None:
    with httpx.Client(base_url=base, timeout=300, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        cid = errors.check(c.post("/cells", json={"policy": "naive"}), 201).json()["id"]
        ready.wait()
        for frames, outcome in steps:
            for f in frames:
                errors.check(c.post(f"/cells/{cid}/frames", files=_upload(f)))
                t0 = time.perf_counter()
                doc = errors.check(c.post(f"/cells/{cid}/plan")).json()
                with lock:
                    lat.append(time.perf_counter() - t0)
            if outcome is not None and doc.get("action") == "execute":
                errors.check(c.post(f"/cells/{cid}/outcome", json=outcome))
        ready.wait()
        c.delete(f"/cells/{cid}")


def main() -> None:
    ap = parser(__doc__, quick="3 parts in the bin (default 9)", smoke="2 parts, 1 pick, 1 cell")
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--cells", default=None, help="concurrent cells per throughput run (default 1,2,4; "
                    "1 with --smoke)")
    args = ap.parse_args()
    counts = [int(x) for x in (args.cells or size(args, "1,2,4", "1,2,4", "1")).split(",")]
    cfg = replace(Config(), seed=args.seed, **{"scene.count": size(args, 9, 3, 2)})
    errors = Errors()
    with tempfile.TemporaryDirectory() as tmp:
        tf = Path(tmp) / "token"
        tf.write_text(TOKEN)
        tf.chmod(0o600)
        port = _port()
        base = f"http://127.0.0.1:{port}"
        env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
        proc = subprocess.Popen([sys.executable, "-m", "binpick", "serve", "--host", "127.0.0.1", "--port",
                                 str(port), "--state-dir", str(Path(tmp) / "state"), "--token-file", str(tf),
                                 "--max-cells", str(max(counts) + 1)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            t0 = time.monotonic()
            while True:
                try:
                    if httpx.get(base + "/health", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if proc.poll() is not None or time.monotonic() - t0 > 180:
                    why = proc.stderr.read() if proc.stderr else ""
                    raise SystemExit(f"binpick serve did not start: {why}")
                time.sleep(0.3)

            steps, lat1 = clear_bin(base, cfg, errors, size(args, 12, 4, 1))
            inproc = in_process(cfg, steps)
            p50 = float(np.percentile(lat1, 50))
            ip50 = float(np.percentile(inproc, 50))
            print(f"clear: {len(steps)} picks, {len(lat1)} plans through the API: p50 {p50:.3f} s, "
                  f"p99 {np.percentile(lat1, 99):.3f} s; in-process Picker.plan p50 {ip50:.3f} s "
                  f"-> overhead {p50 / ip50:.2f}x")

            through: dict[str, float] = {}
            loaded: dict[str, dict[str, float]] = {}
            for n in counts:
                lat: list[float] = []
                lock = threading.Lock()
                ready = threading.Barrier(n + 1)
                threads = [threading.Thread(target=replay, args=(base, steps, errors, lat, lock, ready))
                           for _ in range(n)]
                for t in threads:
                    t.start()
                ready.wait()
                tw = time.perf_counter()
                ready.wait()
                wall = time.perf_counter() - tw
                for t in threads:
                    t.join()
                through[str(n)] = round(len(lat) / wall, 3)
                loaded[str(n)] = {"p50_s": round(float(np.percentile(lat, 50)), 4),
                                  "p99_s": round(float(np.percentile(lat, 99)), 4)}
                print(f"{n} cell(s): {len(lat)} plans in {wall:.1f} s = {through[str(n)]:.2f} plans/s, "
                      f"latency p50 {loaded[str(n)]['p50_s']:.3f} s, p99 {loaded[str(n)]['p99_s']:.3f} s")

            ps = psutil.Process(proc.pid)
            with httpx.Client(base_url=base, timeout=60, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
                cid = errors.check(c.post("/cells", json={"policy": "naive"}), 201).json()["id"]
                light = [lambda: errors.check(c.get(f"/cells/{cid}")), lambda: errors.check(c.get("/cells")),
                         lambda: errors.check(c.get("/metrics")),
                         lambda: errors.check(c.get("/cells/c" + "0" * 32), 404)]
                rss = {}
                for k in range(1, 1001):
                    light[k % len(light)]()
                    if k in (100, 1000):
                        rss[k] = ps.memory_info().rss
            growth = rss[1000] / rss[100] - 1
            print(f"memory: {rss[100] / 2**20:.0f} MiB after 100 requests, {rss[1000] / 2**20:.0f} MiB after "
                  f"1000 ({growth:+.1%}); errors {errors.n}")
            for w in errors.what[:5]:
                print("  error:", w)
        finally:
            proc.kill()
            proc.communicate()
    print(json.dumps({"p50_s": round(p50, 4), "p99_s": round(float(np.percentile(lat1, 99)), 4),
                      "inprocess_p50_s": round(ip50, 4), "overhead_p50": round(p50 / ip50, 3),
                      "plans": len(lat1), "picks": len(steps), "plans_per_s": through, "under_load": loaded,
                      "errors": errors.n, "rss_100_mib": round(rss[100] / 2**20, 1),
                      "rss_1000_mib": round(rss[1000] / 2**20, 1), "memory_growth": round(growth, 4),
                      "cores": os.cpu_count(), "quick": bool(args.quick)}, sort_keys=True))


if __name__ == "__main__":
    main()
