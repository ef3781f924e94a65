"""``binpick collect``: the paper's training data, one naive-policy pick trial per seed.

One trial, in order (the planner sees only the noisy depth frame; ground truth is never read):

1. a fresh seeded scene of ``cfg.scene.count`` parts in ``cfg.scene.layout``, settled by physics
   (:class:`~binpick.sim.world.SimWorld`);
2. one pick of the :class:`~binpick.picking.Picker` with the naive policy and one view: the right
   arm places the wrist camera at the first-capture pose, one depth capture, perception, then
   among the IK-feasible candidates the highest stability index (no discriminator, no contact
   avoidance); its swept-volume feature and ``n_b`` are recorded;
3. execution in physics: approach, close, lift, hold; the outcome comes from MuJoCo.

Each trial is a pure function of ``(config, part, seed)`` (the world owns the seed split), so the
same seeds give the same rows whatever the number of workers. Rows are committed to
``RUN/trials.sqlite`` as trials finish; an interrupted run resumes with the seeds not yet stored.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from binpick.config import Config, config_hash, to_toml
from binpick.errors import DataError, SceneSeedError
from binpick.experiments.store import TrialRecord, TrialStore, record_from
from binpick.parts import Part, get_part

FIGURE_TRIALS = 3  # the first trials of a run (by seed) also write their figures


@dataclass(frozen=True)
class CollectSummary:
    """What a collect run holds after this call (all rows, resumed ones included)."""

    run: Path
    trials: int
    valid: int
    successes: int
    new: int
    seconds: float

    @property
    def success_rate(self) -> float:
        return self.successes / self.valid if self.valid else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"run": str(self.run), "trials": self.trials, "valid": self.valid,
                "successes": self.successes, "success_rate": round(self.success_rate, 4),
                "new": self.new, "seconds": round(self.seconds, 2)}


@functools.lru_cache(maxsize=4)
def _database(part_spec: str, cfg_json: str) -> Any:
    """The part's grasp database, loaded once per process (built and cached on disk if missing)."""
    from binpick.config import config_from_dict
    from binpick.grasping.database import load_or_build

    cfg = config_from_dict(json.loads(cfg_json))
    return load_or_build(_part(part_spec), cfg.hand, cfg.grasping)


@functools.lru_cache(maxsize=8)
def _part(spec: str) -> Part:
    return get_part(spec)


def run_trial(cfg: Config, part_spec: str, seed: int, figures: Path | None = None) -> TrialRecord:
    """Run one naive-policy trial (see the module doc) and return its record (not yet stored)."""
    from binpick.picking import Picker
    from binpick.sim.world import SimWorld

    part = _part(part_spec)
    t0 = time.perf_counter()
    db = _database(part_spec, cfg.model_copy(update={"seed": 0}).model_dump_json())
    try:
        world = SimWorld.build(cfg, part, seed)
    except SceneSeedError as e:  # this seed's pile spilled: an invalid trial, the run goes on
        return replace(record_from(seed, part.name, None, None, {"scene": time.perf_counter() - t0},
                                   config_hash(cfg)), reason=f"scene: {e}")
    with world, Picker.from_config(cfg, part, None, max_views=1, db=db) as picker:
        t1 = time.perf_counter()
        rec = picker.pick_once(world.sensor, world.robot)
        outcome = world.truth.last_outcome  # evaluation only: the simulator's own outcome
    view = rec.views[0]
    tim = {"scene": t1 - t0, "capture": view.capture_s,
           "perception": view.timings.get("perception.total", 0.0),
           "planning": view.timings.get("planning.total", 0.0),
           "execution": rec.timings.get("execute_s", 0.0),
           "total": time.perf_counter() - t0}
    plan = rec.last_round.plan if rec.last_round is not None else None
    extras: dict[str, Any] = {"detected": view.detected, "subset": plan.subset if plan else -1,
                              "counts": dict(plan.counts) if plan else {}, "funnel": view.funnel}
    if rec.executed is None or outcome is None:
        return record_from(seed, part.name, None, None, tim, config_hash(cfg), extras)
    extras.update({"target": outcome.target, "lifted": list(outcome.lifted),
                   "neighbour_displacement": round(outcome.neighbour_displacement, 5),
                   "sim_time": outcome.sim_time})
    if figures is not None and rec.last_round is not None:
        from binpick.picking.figures import plot_chosen_grasp

        plot_chosen_grasp(cfg, part, rec.last_round, figures, f"trial-{seed:05d}")
    return record_from(seed, part.name, rec.executed, outcome, tim, config_hash(cfg), extras)


def _worker_init() -> None:
    """A trial process uses one core (Open3D and BLAS would otherwise start a thread per core) and
    ignores Ctrl-C: the parent process decides what an interrupt stops."""
    import os
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


def _worker_job(job: tuple[str, str, int, str | None]) -> TrialRecord:
    return _worker_trial(*job)


def _worker_trial(cfg_json: str, part_spec: str, seed: int, figures: str | None) -> TrialRecord:
    from binpick.config import config_from_dict

    cfg = config_from_dict(json.loads(cfg_json))
    return run_trial(cfg, part_spec, seed, Path(figures) if figures else None)


def collect(cfg: Config, part_spec: str, trials: int, seed: int, run: Path, workers: int = 1,
            on_trial: Callable[[TrialRecord, int, int], None] | None = None) -> CollectSummary:
    """Run the trials with seeds ``seed .. seed + trials - 1`` into ``run``, resuming.

    on_trial(record, done, total) is called in this process after each row is committed.
    Ctrl-C stops the pool; every row committed so far stays in the store.
    """
    if trials < 1:
        raise DataError(f"--trials must be >= 1 (got {trials})")
    if workers < 1:
        raise DataError(f"--workers must be >= 1 (got {workers})")
    part = _part(part_spec)
    t0 = time.perf_counter()
    run = Path(run)
    seeds = list(range(int(seed), int(seed) + int(trials)))
    figures_dir = run / "figures"
    figure_seeds = set(seeds[:FIGURE_TRIALS])
    new = 0
    with TrialStore(run) as store:
        from binpick.grasping.swept import FeatureParams

        fp = FeatureParams.from_config(cfg.grasping, cfg.hand)
        store.bind(part.name, config_hash(cfg), fp.as_dict(), part.fingerprint)
        (run / "config.toml").write_text(to_toml(cfg))
        todo = store.pending(seeds)
        total = len(seeds)
        done = total - len(todo)

        def commit(rec: TrialRecord) -> None:
            nonlocal done, new
            store.add(rec)
            done += 1
            new += 1
            if on_trial is not None:
                on_trial(rec, done, total)

        if workers == 1 or len(todo) <= 1:
            for s in todo:
                commit(run_trial(cfg, part_spec, s, figures_dir if s in figure_seeds else None))
        else:
            cfg_json = cfg.model_dump_json()
            jobs = [(cfg_json, part_spec, s, str(figures_dir) if s in figure_seeds else None) for s in todo]
            # spawn: no GL context or MuJoCo state is inherited from this process. Workers ignore
            # Ctrl-C; this process stops them (terminate) and keeps every row committed so far.
            pool = get_context("spawn").Pool(min(workers, len(todo)), initializer=_worker_init)
            try:
                for rec in pool.imap_unordered(_worker_job, jobs):
                    commit(rec)
                pool.close()
            except BaseException:
                pool.terminate()
                raise
            finally:
                pool.join()
        recs = store.records()
    summary = CollectSummary(run, len(recs), sum(r.valid for r in recs),
                             sum(r.valid and r.success for r in recs), new, time.perf_counter() - t0)
    (run / "summary.json").write_text(json.dumps(summary.as_dict(), indent=1) + "\n")
    return summary
