"""``binpick demo``: clear one seeded simulated bin with the Picker, and write a report.

The demo is the Picker's pick loop (:mod:`binpick.picking.picker`) on one simulated world
(:class:`~binpick.sim.world.SimWorld`): for every pick the Picker chooses a sensor pose, captures,
merges, perceives and plans, looks again from a planned pose while the best grasp is a predicted
failure (up to ``views.max_views`` captures), then executes in physics. The policy is the learned
one: ``--model``, or a forest trained for the demo on ``--train-trials`` naive trials in other
seeded bins of the demo's own layout and count (the paper's procedure, cached on disk; a set that
cannot teach is extended or refused, :func:`demo_model`); with ``--train-trials 0`` the naive
policy (highest stability index) picks.

The planner sees only depth frames. The world's evaluation-only truth is read after each pick, for
the report (which parts are left, whether a finger touched a neighbour).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from binpick.cache import cache_dir, locked, replacing
from binpick.config import Config, to_toml
from binpick.errors import BinPickError
from binpick.mix import BinMix, bin_mix
from binpick.parts import Part, get_part

TRAIN_SEED = 100_000  # the demo's training scenes start here, away from the demo seeds (ours)


def default_picks(count: int) -> int:
    """Pick attempts at most for a bin of ``count`` parts: 5/3 per part (15 for the paper's 9)."""
    return -(-5 * int(count) // 3)


@dataclass(frozen=True)
class DemoPick:
    """One pick of the demo, as the live table and report show it.

    S_first / S_last: best S of the first and of the last view (None: no grasp, or naive policy).
    outcome: "success", "failure", "invalid" or "skipped"/"none" when nothing was executed.
    touched: other parts a finger touched (simulator's evaluation-only record).
    part: the kind of part the executed grasp took, as perception identified it (None: nothing
    executed); true_part: EVALUATION ONLY, the kind of the part the simulator says the hand went
    for (None: nothing executed, or no part under the hand). pushes: pushes the pick made before
    its last captures (``views.on_failure = "push"``; not attempts).
    """

    pick: int
    views: int
    detected: int
    reused: int
    S_first: float | None
    S_last: float | None
    n_b: int | None
    predicted_success: bool
    rescued: bool
    outcome: str
    touched: tuple[int, ...]
    reason: str
    plan_s: float
    seconds: float
    part: str | None = None
    true_part: str | None = None
    pushes: int = 0


#: the demo collects up to this many times the asked training trials while the set cannot teach
#: (:func:`~binpick.experiments.training.teachability`) (ours)
DEMO_EXTEND = 3
#: the packages a naive trial runs through: their source is part of the demo forest's cache key
TRIAL_SOURCES = ("grasping", "perception", "picking", "robot", "sim", "config.py", "parts.py", "mix.py",
                 "views.py", "geometry.py", "shapes.py", "symmetry.py", "types.py", "experiments/collect.py",
                 "experiments/store.py")


def code_key() -> str:
    """Hash of the source files a naive trial runs (:data:`TRIAL_SOURCES`): a forest trained on
    trials of other code is not read back (~5 ms)."""
    import hashlib

    import binpick

    root = Path(binpick.__file__).parent
    h = hashlib.sha256()
    for name in TRIAL_SOURCES:
        p = root / name
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


def demo_model_dir(cfg: Config, part_spec: str, trials: int) -> Path:
    """Cache folder of the demo's discriminator, keyed by part (geometry), the scene it trains in
    (layout, count and bin size, in the name; every other config value through the config hash),
    trial count, the grasp database the naive trials drew from (its key carries the database
    format) and the trial code (:func:`code_key`): a forest trained on other trials is never read
    back."""
    from binpick.config import config_hash
    from binpick.grasping.database import database_key

    part = get_part(part_spec)
    db = database_key(part, cfg.hand, cfg.grasping)
    b = "x".join(f"{v * 1e3:.0f}" for v in cfg.bin.inner_size)
    scene = f"{cfg.scene.layout}{cfg.scene.count}-bin{b}"
    return cache_dir("demo") / (f"{part.name}-{part.fingerprint}-{scene}-{config_hash(cfg)}-{db}-"
                                f"{code_key()}-{trials}")


def demo_model(cfg: Config, part_spec: str, trials: int, workers: int = 1,
               on_trial: Callable[[Any, int, int], None] | None = None) -> tuple[Path, dict[str, Any]]:
    """A discriminator for the demo, trained on ``trials`` naive trials (seeds from TRAIN_SEED) in
    the demo's own scene (``cfg.scene`` layout and count, ``cfg.bin``).

    While the trials cannot teach (one outcome too rare, :func:`~binpick.experiments.training.
    teachability`), more are collected, up to ``DEMO_EXTEND * trials``: with the paper's naive rule
    (``grasping.naive_target = "stability"``) the extension picks the top-most part instead, as a
    cell clearing a pile would (in 29-part piles the paper's rule succeeded 2 times in 40, the
    top-most part 8), in its own run folder, and the forest learns from those trials. A set still
    degenerate then raises :class:`~binpick.experiments.training.DegenerateTrainingSetError` saying
    what was seen and what to do. Cached under :func:`demo_model_dir`: the first call collects and
    trains (resuming an interrupted collection), later calls return the saved model at once.
    A call made while another process builds the same entry waits for it and returns its model.
    Raises DataError when the trials hold only one outcome.
    """
    from binpick.config import replace
    from binpick.experiments.training import check_teachable, teachability, train_from_runs

    root = demo_model_dir(cfg, part_spec, trials)
    model, info = root / "model.skops", root / "train.json"
    if model.is_file() and info.is_file():
        return model, json.loads(info.read_text())
    with locked(root.with_name(root.name + ".lock")):
        if model.is_file() and info.is_file():  # built by another process while this one waited
            return model, json.loads(info.read_text())
        run, y = root / "run", _collect_y(cfg, part_spec, trials, root / "run", workers, on_trial)
        first = teachability(y)
        n, switched = trials, False
        if not first.ok and cfg.grasping.naive_target == "stability":
            cfg, run, switched = replace(cfg, **{"grasping.naive_target": "top"}), root / "run-top", True
            y = _collect_y(cfg, part_spec, n, run, workers, on_trial)
        while not teachability(y).ok and n < DEMO_EXTEND * trials:
            n = min(DEMO_EXTEND * trials, n + trials)
            y = _collect_y(cfg, part_spec, n, run, workers, on_trial)
        tried = f"the paper's naive rule saw {first.describe()}; " if switched else ""
        check_teachable(y, f"the demo's {n} naive trials ({cfg.scene.count} x {get_part(part_spec).name}, "
                           f"{cfg.scene.layout}, naive_target {cfg.grasping.naive_target})",
                        f"{tried}collected up to {DEMO_EXTEND}x the {trials} asked; the demo picks with the "
                        "naive policy. For a learned one: another layout or count, or a model trained "
                        "elsewhere (--model)")
        res = train_from_runs([run], model, cfg)
        res["trials_asked"], res["trials_collected"] = trials, n
        res["naive_target"] = cfg.grasping.naive_target
        if switched:
            res["paper_rule"] = first.as_dict()
        with replacing(info) as tmp:
            tmp.write_text(json.dumps(res, indent=1) + "\n")
    return model, res


def demo_models(cfg: Config, trials: int, workers: int = 1,
                on_trial: Callable[[Any, int, int], None] | None = None,
                ) -> tuple[dict[str, Path], dict[str, dict[str, Any]]]:
    """A mixed bin's discriminators (``cfg.scene.parts``), one per kind (see
    :mod:`binpick.grasping.mixed` for why not one pooled forest): each kind's is :func:`demo_model`'s
    for a single-kind bin of that part, in the mix's layout with as many parts as the mix (the same
    cached forest a single-kind demo of the part trains). Part name -> model file, and -> its
    training summary. Raises DataError when a kind's trials cannot teach (the mixed bin is then
    picked by the naive policy, for every kind alike)."""
    from binpick.config import replace

    single = replace(cfg, **{"scene.parts": [], "scene.count": cfg.scene.count})
    files: dict[str, Path] = {}
    infos: dict[str, dict[str, Any]] = {}
    offset = 0  # trials of the kinds before: one progress count over all kinds
    for spec in cfg.scene.parts:
        name = get_part(spec.part).name
        tick = None if on_trial is None else (
            lambda rec, done, total, o=offset: on_trial(rec, o + done, total))
        files[name], infos[name] = demo_model(single, spec.part, trials, workers, tick)
        offset += int(infos[name].get("trials_collected", trials))
    return files, infos


def _collect_y(cfg: Config, part_spec: str, n: int, run: Path, workers: int,
               on_trial: Callable[[Any, int, int], None] | None) -> Any:
    """Collect (resume) ``n`` naive trials into ``run``; the outcomes ``(m,)`` of its valid trials."""
    from binpick.experiments.collect import collect
    from binpick.experiments.store import TrialStore

    collect(cfg, part_spec, n, TRAIN_SEED, run, workers, on_trial)
    with TrialStore(run, create=False) as store:
        return store.training_data()[1]


def run_demo(cfg: Config, part_spec: str | None, out: Path, max_picks: int | None = None, model: Any = None,
             on_pick: Callable[[DemoPick], None] | None = None, note: str = "",
             views: int | None = None) -> dict[str, Any]:
    """Clear the bin of ``cfg.seed`` (``cfg.scene.count`` parts of ``part_spec``, or the config's
    mix ``scene.parts`` with ``part_spec`` None, in ``cfg.scene.layout``) with the
    Picker and write to ``out``: ``scene/`` (the first capture), ``picks.json``, ``summary.json``,
    ``report.md``, ``config.toml`` and ``figures/``. ``model``: a discriminator or its file (None:
    the naive policy; a mixed bin: part name -> discriminator or file, one per kind); ``views``:
    captures per pick at most (default ``cfg.views.max_views``);
    ``max_picks``: attempts at most (default :func:`default_picks` of ``cfg.scene.count``);
    ``note`` says where the model came from. Returns the summary."""
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams
    from binpick.perception.figures import plot_grid_series, plot_segments
    from binpick.picking import Picker, PickRecord, PlanRound
    from binpick.picking.figures import plot_chosen_grasp, plot_sensor_poses
    from binpick.sim.snapshot import write_scene
    from binpick.sim.world import SimWorld

    if max_picks is not None and max_picks < 1:
        raise BinPickError(f"--picks must be >= 1 (got {max_picks})")
    if views is not None and views < 1:
        raise BinPickError(f"--views must be >= 1 (got {views})")
    t0 = time.perf_counter()
    mix = bin_mix(cfg, part_spec)
    part = mix.parts[0]
    fp = FeatureParams.from_config(cfg.grasping, cfg.hand)

    def loaded(m: Any, name: str) -> Any:
        return m if isinstance(m, Discriminator) or m is None else Discriminator.load(m, fp, name)

    forest = ({k: loaded(m, k) for k, m in model.items()} if isinstance(model, dict)
              else loaded(model, part.name))
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.toml").write_text(to_toml(cfg))
    figures = out / "figures"
    figures.mkdir(exist_ok=True)

    def first_capture(world: SimWorld, picker: Picker, rnd: PlanRound) -> None:
        if picker.captures == 1:  # the bin as the planner first saw it
            write_scene(world, rnd.frame, out / "scene", with_cloud=True)
            plot_segments(rnd.perception, mix.parts, figures / "segments.png")

    bases: list[Any] = []

    def each_pick(row: DemoPick, records: list[PickRecord], rows: list[DemoPick]) -> None:
        from binpick.io.plan import base_frame_grasp

        ex = records[-1].executed
        bases.append(None if ex is None else base_frame_grasp(cfg, ex.command(cfg.hand.approach_distance)))
        _write_picks(out, rows, records, bases)  # after every pick: an interrupted demo keeps its picks
        if on_pick is not None:
            on_pick(row)

    run = clear_bin(cfg, mix, forest, views=views, max_picks=max_picks, on_pick=each_pick,
                    on_round=first_capture)
    parts, left, stop, rows, records = run.parts, run.left, run.stop, run.rows, run.records
    if records:
        plot_grid_series([r.rounds[-1].perception for r in records], figures / "grid_per_pick.png")
        plot_sensor_poses(run.views, records, figures / "sensor_poses.png")
        first = next((r for r in records if r.executed is not None), None)
        if first is not None:
            plot_chosen_grasp(cfg, mix.part(first.part) if first.part else part, first.rounds[-1], figures,
                              "pick-01")
    summary = _summary(cfg, mix, parts, left, rows, records, bool(forest), note, stop,
                       time.perf_counter() - t0, out, run.max_views)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "report.md").write_text(_report(summary, rows))
    return summary


@dataclass
class BinRun:
    """One bin cleared pick by pick: parts at the start, parts left (ground truth, read after each
    pick), why it stopped, one row and one :class:`~binpick.picking.PickRecord` per pick."""

    parts: int
    left: int
    stop: str
    rows: list[DemoPick]
    records: list[Any]
    max_views: int
    views: Any  # the view planner (binpick.views.ViewPlanner), for figures
    kinds: tuple[str, ...] = ()  # EVALUATION ONLY: the kind of each part at the start (a mixed bin)


PickHook = Callable[[DemoPick, list[Any], list[DemoPick]], None]


def clear_bin(cfg: Config, part: str | Part | BinMix | None, forest: Any, *, seed: int | None = None,
              views: int | None = None, max_picks: int | None = None, on_pick: PickHook | None = None,
              on_round: Callable[[Any, Any, Any], None] | None = None, keep_rounds: bool = True,
              picker: Any = None) -> BinRun:
    """Clear the seeded bin of ``seed`` (default ``cfg.seed``; ``part``: its one kind, or None for
    the config's mix ``scene.parts``, or a :class:`~binpick.mix.BinMix`) with a Picker (``forest``: a
    discriminator, a mixed bin's part name -> discriminator, or None for the naive policy;
    ``views``: captures per pick at most) until it is
    empty, ``max_picks`` attempts were made (default :func:`default_picks` of the bin's parts), or
    nothing more can be executed.

    on_pick(row, records, rows) runs after each pick; on_round(world, picker, round) after each
    planning round. keep_rounds=False drops the frames and clouds from the records (long runs).
    picker: a Picker to clear the bin with instead (reset for the new bin, left open; ``forest``
    and ``views`` are then its own): one that goes on from bin to bin, e.g. learning as it goes."""
    import contextlib
    from dataclasses import replace as dc_replace

    from binpick.picking import Picker
    from binpick.sim.world import SimWorld

    mix = part if isinstance(part, BinMix) else bin_mix(cfg, part)
    rows: list[DemoPick] = []
    records: list[Any] = []
    stop = "pick limit reached"
    if picker is not None:
        picker.reset()
    with SimWorld.build(cfg, mix, seed) as world, \
            (Picker.from_config(cfg, mix.parts, forest, max_views=views) if picker is None
             else contextlib.nullcontext(picker)) as picker:
        parts = len(world.truth.present())
        kinds = tuple(world.truth.kinds())
        max_picks = default_picks(parts) if max_picks is None else max_picks
        hook = None if on_round is None else (lambda rnd: on_round(world, picker, rnd))
        for k in range(1, max_picks + 1):
            if not world.truth.present():  # evaluation only: the bin is empty, nothing to look for
                break
            tp = time.perf_counter()
            rec = picker.pick_once(world.sensor, world.robot, on_round=hook)
            sim = world.truth.last_outcome if rec.outcome is not None else None
            rows.append(_row(k, rec, sim.touched if sim is not None else (), time.perf_counter() - tp,
                             mix, cfg, world.truth.kind_of(sim.target) if sim is not None else None))
            records.append(rec if keep_rounds else dc_replace(rec, rounds=()))
            if on_pick is not None:
                on_pick(rows[-1], records, rows)
            if rec.executed is None:
                stop = rec.stop
                break
        left = len(world.truth.present())
    return BinRun(parts, left, "bin cleared" if left == 0 else stop, rows, records, picker.max_views,
                  picker.views, kinds)


def _write_picks(out: Path, rows: list[DemoPick], records: list[Any], bases: list[Any]) -> None:
    """``picks.json``; ``bases``: each record's executed grasp in the robot's base frame (or None)."""
    picks = []
    for r, rec, base in zip(rows, records, bases, strict=True):
        d = rec.as_dict()
        if base is not None and d["executed"] is not None:  # the grasp as a controller is sent it
            d["executed"]["base"] = base
        picks.append({**asdict(r), "record": d})
    with replacing(out / "picks.json") as tmp:
        tmp.write_text(json.dumps(picks, indent=1) + "\n")


def no_grasp_reason(counts: dict[str, int], hypotheses: Any = (), part: Part | BinMix | None = None,
                    cfg: Config | None = None) -> str:
    """Why a round found no feasible grasp: where the candidates went (``counts`` of the plan,
    with the turned ones of :func:`~binpick.grasping.policy.walk_with_wall_tilts`), then each
    estimated part's pose (position mm, xyz Euler angles deg) and its nearest wall (with ``part``
    and ``cfg``)."""
    from scipy.spatial.transform import Rotation

    from binpick.grasping.candidates import nearest_wall

    c = counts
    text = (f"of {c['candidates']} candidates, {c['pruned']} would take the hand into the bin's"
            f" wall or floor, {c['checked'] - c['feasible']} out of the arm's collision-free"
            f" reach or repeating a failed grasp")
    if c.get("tilted"):
        text += (f"; of {c['tilted']} turned to lean away from a wall, {c['tilted_pruned']} into the "
                 f"wall or floor, {c['tilted_feasible']} feasible")
    poses = []
    for i, h in enumerate(hypotheses):
        T = np.asarray(h.T_world_obj, dtype=np.float64)
        x, y, z = (T[:3, 3] * 1e3).round().astype(int)
        a, b, g = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True).round().astype(int)
        pose = f"part {i} at ({x}, {y}, {z}) mm, rotated ({a}, {b}, {g}) deg"
        if part is not None and cfg is not None:
            kind = part if isinstance(part, Part) else (part.part(h.part) if h.part in part.names
                                                        else part.parts[0])
            V = np.asarray(kind.mesh.vertices, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
            wall, gap = nearest_wall(V, cfg.bin)
            pose += f", {gap * 1e3:.0f} mm from the {wall} wall"
        poses.append(pose)
    return text + ("; " + "; ".join(poses) if poses else "")


def _row(k: int, rec: Any, touched: tuple[int, ...], seconds: float, part: Part | BinMix | None = None,
         cfg: Config | None = None, true_part: str | None = None) -> DemoPick:
    first, last = rec.views[0], rec.views[-1]
    if rec.outcome is None:
        outcome = "skipped" if rec.stop.startswith("predicted failure") else "none"
    else:
        outcome = "success" if rec.success else ("invalid" if not rec.outcome.valid else "failure")
    reason = rec.outcome.reason if rec.outcome is not None else rec.stop
    if rec.stop == "no feasible grasp" and rec.rounds:
        rnd = rec.rounds[-1]
        hyps = getattr(getattr(rnd, "perception", None), "hypotheses", ())
        reason += f" ({no_grasp_reason(rnd.plan.counts, hyps, part, cfg)})"
    return DemoPick(k, len(rec.views), last.detected, last.reused,
                    None if first.S is None else round(first.S, 3),
                    None if last.S is None else round(last.S, 3),
                    last.n_b, rec.predicted_success, rec.rescued, outcome, tuple(touched), reason,
                    round(sum(rec.plan_s), 4), round(seconds, 3), getattr(rec, "part", None),
                    true_part if rec.outcome is not None else None, len(getattr(rec, "pushes", ())))


def mix_summary(mix: BinMix, rows: list[DemoPick]) -> dict[str, Any]:
    """A mixed bin's figures per kind (EVALUATION ONLY, from the rows' true kinds): ``parts_by_kind``
    (at the start), ``picked_by_kind`` and ``identification`` of the executed picks whose target
    the simulator knows (:func:`~binpick.perception.identify.identification_counts`)."""
    from binpick.perception.identify import identification_counts

    done = [r for r in rows if r.true_part is not None and r.part is not None]
    return {"parts_by_kind": dict(zip(mix.names, mix.counts, strict=True)),
            "picked_by_kind": {k: sum(r.outcome == "success" and r.true_part == k for r in rows)
                               for k in mix.names},
            "identification": identification_counts([r.part or "" for r in done],
                                                    [r.true_part or "" for r in done])}


def _summary(cfg: Config, mix: BinMix, parts: int, left: int, rows: list[DemoPick], records: list[Any],
             learned: bool, note: str, stop: str, seconds: float, out: Path,
             max_views: int) -> dict[str, Any]:
    attempts = [r for r in records if r.attempted]
    picked = sum(r.success for r in records)
    plan_s = [s for r in records for s in r.plan_s]
    return {
        "part": mix.describe() if mix.mixed else mix.parts[0].name, "seed": cfg.seed,
        **(mix_summary(mix, rows) if mix.mixed else {}),
        "layout": cfg.scene.layout, "parts": parts, "picked": picked,
        "attempts": len(attempts), "cleared_fraction": round((parts - left) / parts, 4) if parts else 0.0,
        "left_in_bin": left,
        "success_rate": round(picked / len(attempts), 4) if attempts else 0.0,
        "views_per_pick_mean": round(float(np.mean([len(r.views) for r in records])), 3) if records else 0.0,
        "predicted_failure_rescued": sum(r.rescued for r in records),
        "predicted_failure_executed": sum(r.outcome is not None and not r.predicted_success for r in records),
        "pushes": sum(len(r.pushes) for r in records),
        "plan_seconds_median": round(float(np.median(plan_s)), 4) if plan_s else 0.0,
        "max_views": max_views, "policy": "learned" if learned else "naive", "policy_note": note,
        "stopped": stop, "seconds": round(seconds, 2), "out": str(out),
    }


def _report(summary: dict[str, Any], rows: list[DemoPick]) -> str:
    s = summary
    mixed = "identification" in s
    what = s["part"] if mixed else f"{s['parts']} x {s['part']}"
    lines = [
        f"# binpick demo: {what} ({s['layout']}), seed {s['seed']}",
        "",
        f"{s['picked']} of {s['parts']} parts picked in {s['attempts']} attempts "
        f"(success rate {s['success_rate']:.0%}); {s['left_in_bin']} left in the bin ({s['stopped']}). "
        f"Policy: {s['policy_note'] or s['policy']}; up to {s['max_views']} views per pick, "
        f"{s['views_per_pick_mean']:.2f} on average; {s['predicted_failure_rescued']} pick(s) first "
        f"predicted failure were rescued by more views. Median planning round "
        f"{s['plan_seconds_median'] * 1e3:.0f} ms (capture to chosen grasp, physics excluded).",
        "",
        "Every outcome was decided by MuJoCo physics; the planner saw only noisy depth images. "
        "'Fingers touched' comes from the simulator (evaluation only).",
        "",
    ]
    if mixed:
        ident = s["identification"]
        acc = "-" if ident["accuracy"] is None else f"{ident['accuracy']:.0%}"
        picked = ", ".join(f"{k} {n} of {s['parts_by_kind'][k]}" for k, n in s["picked_by_kind"].items())
        lines += [f"Mixed bin: picked {picked}. The kind perception identified for each executed pick "
                  f"was right {ident['right']} times, wrong {ident['wrong']} ({acc}), against the "
                  "simulator's target (evaluation only).", ""]
    lines += [
        "| pick | views | detected | reused | S first view | S last view | n_b | predicted | outcome | "
        "fingers touched | why | plan s |" + (" part (identified / true) |" if mixed else ""),
        "|---|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if mixed else ""),
    ]

    def f(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    for r in rows:
        pred = "success" + (" (rescued)" if r.rescued else "") if r.predicted_success else "failure"
        lines.append(f"| {r.pick} | {r.views} | {r.detected} | {r.reused} | {f(r.S_first)} | {f(r.S_last)} | "
                     f"{'-' if r.n_b is None else r.n_b} | {pred} | {r.outcome} | "
                     f"{', '.join(map(str, r.touched)) or '-'} | {r.reason} | {r.plan_s:.3f} |"
                     + (f" {r.part or '-'} / {r.true_part or '-'} |" if mixed else ""))
    lines += ["", "Pictures:", "",
              "- `scene/view.png`: the bin at the first capture (colour, 3/4 view, noisy depth);",
              "- `figures/segments.png`: segmentation and estimated poses of the first capture;",
              "- `figures/sensor_poses.png`: the sensor poses over the series of picks (paper Fig. 7);",
              "- `figures/grid_per_pick.png`: grid cells per pick, newly captured red, earlier green "
              "(paper Fig. 6);",
              "- `figures/pick-01_swept.png`, `figures/pick-01_feature.png`: the first chosen grasp with "
              "its swept volume (neighbour points red) and its feature (paper Fig. 9).", ""]
    return "\n".join(lines)
