"""binpick serve under load, on 127.0.0.1 only: planning latency against the in-process plan time,
throughput with 1, 2 and 4 cells, errors, and memory after 1,000 requests against 100.

1. One simulated cell clears a seeded bin through the API alone (frames from the simulated
   sensor, outcomes from physics, the client's loop of tests/serve/test_api.py): ``p50_s`` and
   ``p99_s``, the plan latency of a fresh server. Then the overhead, paired: the pick sequence is
   replayed ``reps`` times by a new cell and, in lock-step, by an in-process Picker fed the same
   frames, view marks and outcomes (the same rounds); each frame is planned over HTTP and in
   process one right after the other, in alternating order, so that the load of a shared machine
   hits both alike. ``overhead_p50`` is the median over the plans of (the API's plan latency,
   request to answer as the client sees it, durable save included) / (``Picker.plan`` in process
   on that frame); ``overhead_of_p50s`` the ratio of the two p50s. Split: ``server_plan_ratio``
   (median of the server's own Picker time, the answer's ``timings.plan_s``, over the in-process
   one: the planner inside the service against outside) and ``service_p50_ms`` (median latency
   minus the server's Picker time: the JSON, the save with its fsyncs, HTTP).
2. N = 1, 2, 4 cells at once each replay that pick sequence (frames posted, plan, the recorded
   outcome reported): ``plans_per_s`` per N and the latency under load.
3. Light requests (GET a cell, the list, /metrics, an unknown id): the server's resident memory
   after 100 and after 1,000 of them.
4. The operator page open: the pick sequence replayed by one cell with and without a client that
   polls as ``operator.html`` does (the cell list every 2 s; a cell's details when its files
   changed; a picture when what it shows changed, with If-None-Match), alternately, ``reps`` times each:
   ``page_open_slowdown`` = plan p50 page open / page closed (target <= 1.1).
5. Restart: N cells registered (16), the server SIGKILLed and started again on their folder:
   ``restart_s`` from the process start to /health answering (target <= 2 s), against
   ``start_empty_s``, the first start of this run (on an empty folder); ``first_request_s``: a stored
   cell's first request (its Picker built then).

Prints the figures, then one JSON object as the last line. ``--quick``: 3 parts in the bin, 5
paired replays; ``--smoke``: 2 parts, one pick, one paired replay, no throughput runs, 1 cell
restarted (CI runs it; the server's two starts are most of its time). Full: 9 parts, 3 paired replays.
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
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("MUJOCO_GL", "egl")

import httpx  # noqa: E402
import psutil  # noqa: E402

from _bench import emit, parser, size  # noqa: E402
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


def paired(base: str, cfg: Config, steps: list, errors: Errors, reps: int) -> dict[str, list[float]]:
    """Phase 1's overhead (module doc): ``reps`` replays of ``steps``, each frame planned by a new
    cell over HTTP and by an in-process Picker kept in lock-step, in alternating order. Returns
    the per-plan ``http`` latencies, the server's own ``server`` Picker seconds and the ``local``
    (in-process ``Picker.plan``) seconds, aligned."""
    from binpick.parts import get_part
    from binpick.picking import Picker
    from binpick.serve.cells import view_index

    out: dict[str, list[float]] = {"http": [], "server": [], "local": []}
    with httpx.Client(base_url=base, timeout=300, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        for _ in range(reps):
            cid = errors.check(c.post("/cells", json={"policy": "naive"}), 201).json()["id"]
            with Picker.from_config(cfg, get_part("rect")) as picker:
                doc: dict = {}
                for frames, outcome in steps:
                    for f in frames:
                        errors.check(c.post(f"/cells/{cid}/frames", files=_upload(f)))
                        if (idx := view_index(picker.views, f.T_world_cam)) is not None:
                            picker.mark_used(idx)  # as the cell does with a posted frame

                        for how in ("local", "http") if len(out["local"]) % 2 == 0 else ("http", "local"):
                            t0 = time.perf_counter()
                            if how == "http":
                                doc = errors.check(c.post(f"/cells/{cid}/plan")).json()
                            else:
                                picker.plan(f)
                            out[how].append(time.perf_counter() - t0)
                        picker.captures += 1
                        out["server"].append(float(doc.get("timings", {}).get("plan_s", np.nan)))
                    if outcome is not None and doc.get("action") == "execute":
                        errors.check(c.post(f"/cells/{cid}/outcome", json=outcome))
                        picker.report_outcome(np.asarray(doc["grasp"]["T_world_tcp"]), outcome["success"],
                                              outcome["valid"])
                    picker.begin_pick()
            errors.check(c.delete(f"/cells/{cid}"))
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


class Page(threading.Thread):
    """A client polling as ``operator.html`` does (module doc, 4) until :meth:`stop`."""

    def __init__(self, base: str, errors: Errors, poll_s: float = 2.0) -> None:
        super().__init__(daemon=True)
        self.base, self.errors, self.poll_s = base, errors, poll_s
        self.done = threading.Event()
        self.seen: dict[str, dict] = {}
        self.requests = 0
        self.busy_s = 0.0  # the page's requests' latencies summed: an upper bound of its server time

    def get(self, c: httpx.Client, path: str, **kw: Any) -> httpx.Response:
        t0 = time.perf_counter()
        r = c.get(path, **kw)
        self.busy_s += time.perf_counter() - t0
        self.requests += 1
        return r

    def run(self) -> None:
        auth = {"Authorization": f"Bearer {TOKEN}"}
        with httpx.Client(base_url=self.base, timeout=300, headers=auth) as c:
            while not self.done.is_set():
                for cell in self.errors.check(self.get(c, "/cells")).json()["cells"]:
                    was = self.seen.setdefault(cell["id"], {"tags": {}})
                    if not cell["loaded"]:
                        continue
                    if cell["gen"] != was.get("gen"):
                        r = self.get(c, f"/cells/{cell['id']}")
                        if r.status_code == 404:
                            continue  # deleted since the list: the page shows it no more
                        self.errors.check(r)
                        was["gen"] = cell["gen"]
                    for what, no in (("depth", "frame_no"), ("scene", "plan_no")):
                        if cell[no] != was.get(no) and (what == "scene" or cell[no]):
                            tag = was["tags"].get(what)
                            r = self.get(c, f"/cells/{cell['id']}/{what}.png",
                                         headers={"If-None-Match": tag} if tag else {})
                            if r.status_code not in (200, 304, 404):  # 404: deleted since the list
                                self.errors.check(r)
                            was["tags"][what], was[no] = r.headers.get("etag"), cell[no]
                self.done.wait(self.poll_s)

    def stop(self) -> None:
        self.done.set()
        self.join()


def replay_one(base: str, steps: list, errors: Errors) -> list[float]:
    """The pick sequence replayed by one new cell: plan latencies."""
    lat: list[float] = []
    ready = threading.Barrier(1)
    replay(base, steps, errors, lat, threading.Lock(), ready)
    return lat


def start_server(state: Path, tf: Path, port: int, max_cells: int) -> tuple[subprocess.Popen, float]:
    """``binpick serve`` on ``state``; returns it and the seconds from its start to /health."""
    base = f"http://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "binpick", "serve", "--host", "127.0.0.1", "--port",
                             str(port), "--state-dir", str(state), "--token-file", str(tf),
                             "--max-cells", str(max_cells)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    while True:
        try:
            if httpx.get(base + "/health", timeout=1).status_code == 200:
                return proc, time.monotonic() - t0
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() - t0 > 180:
            proc.kill()
            why = proc.communicate()[1]
            raise SystemExit(f"binpick serve did not start: {why}")
        time.sleep(0.02)


def restart(tmp: Path, tf: Path, n: int, errors: Errors) -> dict[str, float]:
    """Phase 5: ``n`` cells registered, SIGKILL, the start again timed (its figure against an
    empty start is made in :func:`main`)."""
    state = tmp / "restart"
    port = _port()
    proc, _ = start_server(state, tf, port, n)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=300,
                          headers={"Authorization": f"Bearer {TOKEN}"}) as c:
            ids = [errors.check(c.post("/cells", json={"policy": "naive", "name": f"line-{k}"}), 201)
                   .json()["id"] for k in range(n)]
    finally:
        proc.kill()  # SIGKILL
        proc.communicate()
    port = _port()
    proc, restart_s = start_server(state, tf, port, n)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=300,
                          headers={"Authorization": f"Bearer {TOKEN}"}) as c:
            health = c.get("/health").json()
            t0 = time.perf_counter()
            errors.check(c.get(f"/cells/{ids[0]}"))
            first = time.perf_counter() - t0
    finally:
        proc.kill()
        proc.communicate()
    if health["cells"] != n:
        errors.n += 1
        errors.what.append(f"restart: {health['cells']} cells back of {n}")
    return {"restart_s": round(restart_s, 3), "first_request_s": round(first, 3), "restart_cells": n}


def main() -> None:
    ap = parser(__doc__, quick="3 parts in the bin (default 9), 5 paired replays (default 3)",
                smoke="2 parts, one pick, one paired replay, no throughput runs, 1 cell restarted")
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--cells", default="1,2,4", help="concurrent cells per throughput run")
    ap.add_argument("--restart-cells", type=int, default=16, help="cells registered before the restart")
    args = ap.parse_args()
    counts = [] if args.smoke else [int(x) for x in args.cells.split(",")]  # smoke: phase 4 replays one
    n_restart = 1 if args.smoke else args.restart_cells
    cfg = replace(Config(), seed=args.seed, **{"scene.count": size(args, 9, 3, 2)})
    errors = Errors()
    with tempfile.TemporaryDirectory() as tmp:
        tf = Path(tmp) / "token"
        tf.write_text(TOKEN)
        tf.chmod(0o600)
        port = _port()
        base = f"http://127.0.0.1:{port}"
        # the first start, on an empty folder: restart_s's baseline
        proc, empty_s = start_server(Path(tmp) / "state", tf, port, max(counts, default=1) + 2)
        try:
            steps, lat1 = clear_bin(base, cfg, errors, size(args, 12, 4, 1))
            p50 = float(np.percentile(lat1, 50))
            print(f"clear: {len(steps)} picks, {len(lat1)} plans through the API of a fresh server: p50 "
                  f"{p50:.3f} s, p99 {np.percentile(lat1, 99):.3f} s")
            reps = size(args, 3, 5, 1)
            pair = paired(base, cfg, steps, errors, reps)
            http, server, local = (np.asarray(pair[k]) for k in ("http", "server", "local"))
            overhead = float(np.median(http / local))
            of_p50s = float(np.median(http) / np.median(local))
            server_ratio = float(np.nanmedian(server / local))
            service_ms = float(np.nanmedian(http - server)) * 1e3
            print(f"paired ({reps} replays, {len(http)} plans, each frame over HTTP and in process in turn): "
                  f"p50 {np.median(http):.3f} s through the API, {np.median(local):.3f} s in process -> "
                  f"overhead_p50 {overhead:.3f} (median of the per-plan ratios; target <= 1.2; ratio of the "
                  f"p50s {of_p50s:.3f}); the server's own Picker time / in process {server_ratio:.3f}, "
                  f"the service's own time (JSON, durable save, HTTP) {service_ms:.1f} ms a plan")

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
                n_light = 100 if args.smoke else 1000
                light_s = []
                for k in range(1, n_light + 1):
                    t0 = time.perf_counter()
                    light[k % len(light)]()
                    light_s.append(time.perf_counter() - t0)
                    if k in (n_light // 10, n_light):
                        rss[k] = ps.memory_info().rss
                errors.check(c.delete(f"/cells/{cid}"))
            growth = rss[n_light] / rss[n_light // 10] - 1
            print(f"memory: {rss[n_light // 10] / 2**20:.0f} MiB after {n_light // 10} requests, "
                  f"{rss[n_light] / 2**20:.0f} MiB after {n_light} ({growth:+.1%}); a light request "
                  f"p50 {np.median(light_s) * 1e3:.1f} ms")

            closed: list[float] = []
            opened: list[float] = []
            page_requests, page_busy, open_wall = 0, 0.0, 0.0
            for k in range(reps):  # alternately, closed first and open first in turn, so that drift hits both
                for is_open in (False, True) if k % 2 == 0 else (True, False):
                    if not is_open:
                        closed += replay_one(base, steps, errors)
                        continue
                    page = Page(base, errors, 0.1 if args.smoke else 2.0)  # smoke: poll often, to run it
                    page.start()
                    tw = time.perf_counter()
                    opened += replay_one(base, steps, errors)
                    open_wall += time.perf_counter() - tw
                    page.stop()
                    page_requests, page_busy = page_requests + page.requests, page_busy + page.busy_s
            slowdown = float(np.percentile(opened, 50)) / float(np.percentile(closed, 50))
            print(f"page: plan p50 {np.percentile(closed, 50):.3f} s closed, {np.percentile(opened, 50):.3f} "
                  f"s open ({page_requests} page requests, {page_busy:.3f} s of {open_wall:.1f} s) -> "
                  f"page_open_slowdown {slowdown:.3f} (target <= 1.1)")
        finally:
            proc.kill()
            proc.communicate()
        rs = restart(Path(tmp), tf, n_restart, errors) | {"start_empty_s": round(empty_s, 3)}
        print(f"restart with {n_restart} cells: /health after {rs['restart_s']:.2f} s (an empty start "
              f"{rs['start_empty_s']:.2f} s; target <= 2 s); a stored cell's first request "
              f"{rs['first_request_s']:.2f} s")
        print(f"errors {errors.n}")
        for w in errors.what[:5]:
            print("  error:", w)
    emit({"p50_s": round(p50, 4), "p99_s": round(float(np.percentile(lat1, 99)), 4),
          "overhead_p50": round(overhead, 3), "overhead_of_p50s": round(of_p50s, 3),
          "paired_http_p50_s": round(float(np.median(http)), 4),
          "inprocess_p50_s": round(float(np.median(local)), 4), "paired_plans": len(http),
          "paired_reps": reps,
          "server_plan_ratio": round(server_ratio, 3), "service_p50_ms": round(service_ms, 1),
          "light_p50_ms": round(float(np.median(light_s)) * 1e3, 2),
          "plans": len(lat1), "picks": len(steps), "plans_per_s": through, "under_load": loaded,
          "errors": errors.n, "rss_first_mib": round(rss[n_light // 10] / 2**20, 1),
          "rss_last_mib": round(rss[n_light] / 2**20, 1), "light_requests": n_light,
          "memory_growth": round(growth, 4), "page_open_slowdown": round(slowdown, 3),
          "page_closed_p50_s": round(float(np.percentile(closed, 50)), 4),
          "page_requests": page_requests, "page_busy_fraction": round(page_busy / open_wall, 4),
          "page_open_p50_s": round(float(np.percentile(opened, 50)), 4), **rs,
          "cores": os.cpu_count()}, args, sort_keys=True)

if __name__ == "__main__":
    main()
