"""The ``binpick`` command line.

Every command accepts ``--config`` (a TOML file) and ``--json`` (print one JSON object as the
last line of standard output). Commands that work on parts or scenes also take ``--part`` (a
built-in name or a mesh path) and ``--seed``. Errors print a message and exit non-zero, never a
traceback.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, NoReturn

import numpy as np
import typer

from binpick.config import Config, load_config, to_toml
from binpick.errors import BinPickError

_T_IMPORT = time.perf_counter()


def process_start() -> float:
    """``time.perf_counter()`` value of this process' launch (Linux: from /proc; else this module's
    import), so ``binpick plan`` can report its start-up (interpreter + imports)."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        import os

        age = time.clock_gettime(time.CLOCK_BOOTTIME) - ticks / os.sysconf("SC_CLK_TCK")
        return time.perf_counter() - max(age, 0.0)
    except (OSError, ValueError, IndexError, AttributeError):
        return _T_IMPORT


app = typer.Typer(add_completion=False, pretty_exceptions_enable=False, no_args_is_help=True,
                  help="Learning-based industrial bin picking with iterative visual recognition.")
config_app = typer.Typer(add_completion=False, no_args_is_help=True, help="Inspect the config.")
app.add_typer(config_app, name="config")

ConfigOpt = Annotated[Path | None, typer.Option("--config", "-c", help="TOML config file.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object as the last line.")]
PartOpt = Annotated[str, typer.Option("--part", "-p", help="Built-in part (rect, cyl) or mesh path.")]
MixPartOpt = Annotated[list[str] | None, typer.Option(
    "--part", "-p", help="Built-in part (rect, cyl) or mesh path (default rect); repeat it for a mixed bin "
    "(the part count split evenly among the kinds; a config's scene.parts gives other counts).")]
SeedOpt = Annotated[int | None, typer.Option("--seed", "-s", help="Seed (overrides config).")]


def get_config(path: Path | None, seed: int | None = None, **overrides: Any) -> Config:
    """The effective config: file (or defaults), then ``--seed`` and other overrides."""
    if seed is not None:
        if seed < 0:
            raise BinPickError(f"--seed must be >= 0 (got {seed})")
        overrides["seed"] = seed
    return load_config(path, **overrides)


def one_kind_config(command: str, path: Path | None, seed: int | None = None, **overrides: Any) -> Config:
    """:func:`get_config` for a ``command`` that works on one kind of part: a mixed bin's config
    (``scene.parts``) is refused, naming the commands that take it."""
    from binpick.mix import require_one_kind

    cfg = get_config(path, seed, **overrides)
    require_one_kind(cfg, command)
    return cfg


def emit(result: dict[str, Any], as_json: bool, human: str | None = None) -> None:
    """Print a result: a human summary, and with ``--json`` one strict JSON object (``null`` for
    NaN) as the last line."""
    if human:
        typer.echo(human)
    if as_json:
        from binpick.io.strict import dumps

        typer.echo(dumps(result, sort_keys=True))


@config_app.command("show")
def config_show(config: ConfigOpt = None, as_json: JsonOpt = False) -> None:
    """Print the effective config (defaults from the paper, ours where it is silent)."""
    cfg = get_config(config)
    if as_json:
        typer.echo(json.dumps(cfg.model_dump(mode="json"), sort_keys=True))
    else:
        typer.echo(to_toml(cfg), nl=False)


# --- cell commands (scene, demo) -------------------------------------------------------------

LayoutOpt = Annotated[str | None, typer.Option("--layout", "-l",
                                                help="flat, tight or pile (default: config).")]
CountOpt = Annotated[int | None, typer.Option("--count", "-n", help="Number of parts (default: config).")]


@app.command("scene")
def scene_cmd(
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Folder for depth.png, camera.json, "
                                             "scene.json, view.png.")] = None,
    bag: Annotated[Path | None, typer.Option("--bag", help="Also (or only) write the capture as a ROS 2 "
                                             "bag folder: 16UC1 depth, CameraInfo and /tf.")] = None,
    bag_storage: Annotated[str, typer.Option("--bag-storage", help="mcap or sqlite3.")] = "mcap",
    part: MixPartOpt = None,
    seed: SeedOpt = None,
    layout: LayoutOpt = None,
    count: CountOpt = None,
    config: ConfigOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Build a seeded scene, capture it from the default sensor pose and write it to --out
    (and/or as a ROS 2 bag with --bag)."""
    import tempfile

    from binpick.sim.snapshot import capture_scene

    if out is None and bag is None:
        raise BinPickError("give --out DIR and/or --bag FILE")
    if bag is not None:
        from binpick.errors import require_extra

        if bag_storage not in ("mcap", "sqlite3"):
            raise BinPickError(f"--bag-storage must be mcap or sqlite3 (got {bag_storage!r})")
        if bag.exists():
            raise BinPickError(f"--bag {bag} exists already: a ROS 2 bag is a new folder")
        require_extra("rosbags", "ros")
    cfg, spec = _part_or_mix(get_config(config, seed, **_layout(layout)), part, count)
    with tempfile.TemporaryDirectory() as tmp:
        res = capture_scene(cfg, spec, out if out is not None else Path(tmp) / "scene",
                            count=count if spec is not None else None)
        s = dict(res.summary)
        if out is None:
            s.pop("out")
    where = [] if out is None else [str(s["out"])]
    if bag is not None:
        from binpick.io.bag import write_bag

        s["bag"] = str(write_bag(bag, [res.frame], storage=bag_storage))  # type: ignore[arg-type]
        where.append(f"{s['bag']} ({bag_storage})")
    emit(s, as_json, f"{s['parts']} x {s['part']} ({s['layout']}, seed {s['seed']}): "
                     f"{s['valid_fraction']:.1%} valid pixels -> {', '.join(where)} ({s['seconds']:.2f} s)")


@app.command("export-bop")
def export_bop_cmd(
    out: Annotated[Path, typer.Option("--out", "-o", help="BOP dataset folder: camera.json, models/, "
                                      "test/SCENE/.")],
    part: PartOpt = "rect",
    scenes: Annotated[int, typer.Option("--scenes", help="Seeded scenes (scene k: seed SEED + k).")] = 5,
    seed: SeedOpt = None,
    layout: LayoutOpt = None,
    count: CountOpt = None,
    config: ConfigOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Write seeded simulated scenes in the BOP layout (depth, poses, visible fractions, model)."""
    from binpick.experiments.bop import export_bop
    from binpick.io.paths import check_out_dir

    check_out_dir(out)
    if scenes < 1:
        raise BinPickError(f"--scenes must be >= 1 (got {scenes})")
    cfg = one_kind_config("binpick export-bop", config, seed, **_layout(layout))
    s = export_bop(cfg, part, scenes, out, count=count)
    emit(s, as_json, f"{s['scenes']} scenes, {s['instances']} x {s['part']} ({s['layout']}), mean visible "
                     f"fraction {s['mean_visib_fract']} -> {s['out']} ({s['seconds']:.1f} s)")


def _part_or_mix(cfg: Config, parts: list[str] | None, count: int | None = None) -> tuple[Config, str | None]:
    """The config and the part spec of a command's ``--part`` options: one part (default rect), or
    None for a mixed bin: the config's ``scene.parts``, or several ``--part`` (``count``, default
    ``scene.count``, split evenly among them, the first kinds one more where it does not divide)."""
    from binpick.config import replace

    if not parts:
        return cfg, None if cfg.scene.parts else "rect"
    if len(parts) == 1:
        return cfg, parts[0]
    if cfg.scene.parts:
        raise BinPickError(f"--part {' --part '.join(parts)} and the config's scene.parts both say what the "
                           "bin holds: give one of them")
    n = cfg.scene.count if count is None else int(count)
    if n < len(parts):
        raise BinPickError(f"{n} parts cannot hold {len(parts)} kinds: give --count {len(parts)} or more")
    mix = [{"part": p, "count": n // len(parts) + (k < n % len(parts))} for k, p in enumerate(parts)]
    return replace(cfg, **{"scene.parts": mix, "scene.count": n}), None


@app.command("demo")
def demo_cmd(
    part: MixPartOpt = None,
    seed: SeedOpt = None,
    layout: LayoutOpt = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Run folder (default: "
                                             "RUNS/demo-<time>/).")] = None,
    runs: Annotated[Path, typer.Option("--runs", help="Parent of the default run folder.")] = Path("runs"),
    views: Annotated[int | None, typer.Option("--views", "-k", help="Captures per pick at most "
                                              "(default: config views.max_views, the paper's 3).")] = None,
    picks: Annotated[int | None, typer.Option("--picks", help="Pick attempts at most (default: 5/3 of "
                                              "the bin's parts, 15 for 9).")] = None,
    model: Annotated[Path | None, typer.Option("--model", help="Discriminator from 'binpick train' "
                                               "(default: one trained for the demo).")] = None,
    train_trials: Annotated[int, typer.Option("--train-trials", help="Naive trials the demo's own "
                                              "discriminator learns from (cached); 0 = the naive "
                                              "policy picks.")] = 40,
    workers: Annotated[int, typer.Option("--workers", "-w", help="Processes for the training trials.")] = 2,
    config: ConfigOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Clear a seeded bin with the Picker (views planned, up to 3 captures per pick, learned policy,
    physics) and write a report to runs/demo-<time>/ (or --out)."""
    import time as _time

    from binpick.errors import DataError
    from binpick.experiments.demo import DemoPick, demo_model, demo_models, run_demo

    cfg = get_config(config, seed, **_layout(layout), **({"views.max_views": views} if views else {}))
    from binpick.mix import bin_mix

    cfg, spec = _part_or_mix(cfg, part)
    mix = bin_mix(cfg, spec)  # an unknown part, a broken mesh or --part with scene.parts stops here
    if views is not None and views < 1:
        raise BinPickError(f"--views must be >= 1 (got {views})")
    if model is not None and not model.is_file():
        raise BinPickError(f"model file not found: {model}")
    if train_trials < 0 or workers < 1:
        raise BinPickError(f"--train-trials must be >= 0 and --workers >= 1 (got {train_trials}, {workers})")
    if out is not None and out.exists() and not out.is_dir():
        raise BinPickError(f"--out {out} exists and is not a folder")
    if mix.mixed and model is not None:
        raise BinPickError(f"--model is one discriminator; a mixed bin ({mix.describe()}) is grasped "
                           "with one per kind: leave --model out and the demo trains them (or "
                           "--train-trials 0)")
    forest: Any = None
    if model is not None:  # a foreign or incompatible file is refused before any work
        forest = _load_model(cfg, model, mix.parts[0].name)
    note = f"learned, discriminator {model}" if model is not None else "naive (highest stability index)"
    if model is None and train_trials > 0 and mix.mixed:
        typer.echo(f"demo: a mixed bin: one discriminator per kind ({', '.join(mix.names)}), each learns "
                   f"from {train_trials} naive pick trials in other seeded bins of that kind alone "
                   "(once; cached)")
        try:
            with trial_progress("training trials", train_trials * len(mix.parts)) as on_trial:
                files, infos = demo_models(cfg, train_trials, workers, on_trial)
            forest = {k: _load_model(cfg, f, k) for k, f in files.items()}
            note = "learned, one random forest per kind: " + "; ".join(
                f"{k} on {i['samples']} naive trials ({i['successes']} successes), {i['folds']}-fold "
                f"accuracy {i['cv_accuracy']:.2f}" for k, i in infos.items())
        except DataError as exc:
            note = f"naive for every kind ({exc})"
        except KeyboardInterrupt:
            _fail("interrupted: the training trials finished so far are kept; rerun to resume", 130)
        typer.echo(f"demo: policy {note}")
    elif model is None and train_trials > 0:
        typer.echo(f"demo: the discriminator learns from {train_trials} naive pick trials in other seeded "
                   "bins (once; cached)")
        try:
            with trial_progress("training trials", train_trials) as on_trial:
                trained, info = demo_model(cfg, spec or "rect", train_trials, workers, on_trial)
            forest = _load_model(cfg, trained, mix.parts[0].name)
            note = (f"learned: random forest on {info['samples']} naive trials ({info['successes']} "
                    f"successes), {info['folds']}-fold accuracy {info['cv_accuracy']:.2f}")
            if "paper_rule" in info:
                pr = info["paper_rule"]
                note += (f"; they pick the top-most part: the paper's naive rule gave {pr['successes']} "
                         f"successes in {pr['samples']}, a set that cannot teach")
            if info.get("trials_collected", train_trials) > train_trials:
                note += f" (collected {info['trials_collected']}: {train_trials} could not teach)"
        except DataError as exc:
            note = f"naive ({exc})"
        except KeyboardInterrupt:
            _fail("interrupted: the training trials finished so far are kept; rerun to resume", 130)
        typer.echo(f"demo: policy {note}")
    if out is None:
        stamp = _time.strftime("%Y%m%d-%H%M%S", _time.gmtime())
        out = runs / f"demo-{stamp}"
        k = 1
        while out.exists():
            k += 1
            out = runs / f"demo-{stamp}-{k}"
    what = mix.describe() if mix.mixed else f"{cfg.scene.count} x {spec}"
    typer.echo(f"demo: clearing {what} ({cfg.scene.layout}, seed {cfg.seed}), up to "
               f"{cfg.views.max_views} view(s) per pick -> {out}")
    typer.echo(f"{'pick':>4}  {'views':>5}  {'seen':>4}  {'S first':>7}  {'S last':>6}  {'n_b':>3}  "
               f"{'outcome':8}  {'secs':>5}  why")

    def show(r: DemoPick) -> None:
        def f(x: float | None) -> str:
            return "-" if x is None else f"{x:.2f}"

        rescued = " (rescued)" if r.rescued else ""
        typer.echo(f"{r.pick:4d}  {r.views:5d}  {r.detected:4d}  {f(r.S_first):>7}  {f(r.S_last):>6}  "
                   f"{'-' if r.n_b is None else r.n_b:>3}  {r.outcome:8}  {r.seconds:5.2f}  "
                   f"{r.reason}{rescued}")

    try:
        s = run_demo(cfg, spec, out, picks, forest, show, note)
    except KeyboardInterrupt:
        _fail(f"interrupted: the picks finished so far are in {out}/picks.json", 130)
    ident = ""
    if "identification" in s:
        i = s["identification"]
        ident = (f"; kind identified right in {i['right']} of {i['right'] + i['wrong']} executed picks ("
                 + ", ".join(f"{k} {n}/{s['parts_by_kind'][k]} picked"
                             for k, n in s["picked_by_kind"].items())
                 + ")")
    human = (f"{s['picked']} of {s['parts']} parts picked in {s['attempts']} attempts, "
             f"{s['left_in_bin']} left "
             f"({s['stopped']}); {s['views_per_pick_mean']:.2f} views per pick, "
             f"{s['predicted_failure_rescued']} rescued by more views{ident} [{s['seconds']:.1f} s]\n"
             f"wrote {s['out']}/: report.md (read this), scene/view.png, figures/*.png, picks.json")
    emit(s, as_json, human)


def _layout(layout: str | None) -> dict[str, Any]:
    """``--layout`` as a config override, so the saved config says what ran."""
    return {} if layout is None else {"scene.layout": layout}


def _load_model(cfg: Config, model: Path, part: str) -> Any:
    """The discriminator in ``model`` for the part called ``part`` (its name, not a path)."""
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams

    return Discriminator.load(model, FeatureParams.from_config(cfg.grasping, cfg.hand), part)


# --- robot commands --------------------------------------------------------------------------

robot_app = typer.Typer(add_completion=False, no_args_is_help=True,
                        help="The robot's kinematics (from its description).")
app.add_typer(robot_app, name="robot")


@robot_app.command("check")
def robot_check(config: ConfigOpt = None, as_json: JsonOpt = False) -> None:
    """Reachability of the cell for the configured robot and camera mount: grasp grids over the bin
    floor, the reachable view candidates and on which sides of the bin (wrist camera), or the fixed
    cameras' coverage of the floor."""
    from binpick.robot import RobotModel
    from binpick.robot.reach import check_cell

    cfg = get_config(config)
    out = check_cell(RobotModel.from_config(cfg))
    lines = [f"robot {out['robot']}, camera mount {out['mount']}; base in the bin's frame "
             f"{out['base_in_world']['xyz']} (quat xyzw {out['base_in_world']['quat_xyzw']}), "
             f"bin in the base frame {out['bin_pose_in_base']['xyz']}"]
    for name in ("topdown", "tilt30"):
        n, ik, feas = (out[f"grasps_{name}{k}"] for k in ("", "_ik", "_feasible"))
        lines.append(f"{name:8s} grasps over the floor: {n:4d}, IK {ik:.3f}, IK + collision-free {feas:.3f}")
    lines.append(f"bin floor (1 cm cells) with a straight-down grasp at the floor, approach included: "
                 f"{out['floor_topdown_reachable']:.3f}")
    if out["mount"] == "fixed":
        lines.append(f"fixed cameras: {out['fixed_cameras']}, floor coverage each "
                     f"{out['fixed_floor_coverage']}, together {out['fixed_floor_coverage_any']:.3f}")
        emit(out, as_json, "\n".join(lines))
        return
    for pose in out["sensor_poses"]:
        lines.append(f"sensor at {pose['eye']}: {'reachable' if pose['reachable'] else 'NOT reachable'}")
    lines.append(f"sensor poses over the upper hemisphere ({out['sensor_hemisphere_poses']}): "
                 f"{out['sensor_hemisphere_reachable']:.3f} reachable")
    n_views, dropped = out["view_candidates"], out["view_candidates_rejected"]
    tilts = f", tilts {out['view_candidates_tilt_deg']} deg" if n_views else ""
    lines.append(f"view candidates: {n_views or 'NONE'} of {out['view_candidates_tried']} reachable{tilts} "
                 f"(dropped: {dropped})")
    sides = ", ".join(f"{k} {v}" for k, v in out["view_candidates_sides"].items() if v)
    lines.append(f"reachable view candidates by side of the bin: {sides or 'none'}")
    emit(out, as_json, "\n".join(lines))



# --- part commands (part check) --------------------------------------------------------------

part_app = typer.Typer(add_completion=False, no_args_is_help=True, help="A user's own part (mesh).")
app.add_typer(part_app, name="part")


@part_app.command("check")
def part_check(
    mesh: Annotated[Path, typer.Argument(help="The part's mesh (.stl, .obj, .ply), in metres.")],
    out: Annotated[Path, typer.Option("--out", "-o",
                                      help="Folder for grasps.png and perception.png.")] = Path("part-check"),
    scenes: Annotated[int, typer.Option("--scenes", help="Seeded scenes of the perception self-test.")] = 5,
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Check a mesh before using it as a part: validation, symmetry, resting poses, grasps, a
    perception self-test on seeded scenes, and a verdict."""
    from binpick.errors import PartError
    from binpick.experiments.partcheck import check_part

    if scenes < 1:
        raise BinPickError(f"--scenes must be >= 1 (got {scenes})")
    cfg = one_kind_config("binpick part check", config, seed)
    try:
        res = check_part(cfg, mesh, out, scenes)
    except PartError as exc:
        emit({"part": mesh.stem, "verdict": "unusable", "reasons": [str(exc)],
              "problems": [{"problem": "the mesh cannot be a part", "cause": str(exc),
                            "fix": "as the cause says"}]}, as_json, f"verdict: unusable: {exc}")
        raise typer.Exit(1) from None
    m, g, p = res["mesh"], res["grasps"], res["perception"]
    ext = " x ".join(f"{e:.1f}" for e in m["extents_mm"])

    def num(x: float | None, unit: str) -> str:
        return "n/a" if x is None else f"{x} {unit}"

    if p.get("error"):
        test = f"perception self-test: not run ({p['error']})"
    else:
        test = (f"perception self-test ({p['scenes']} scenes): found {p['found']} of {p['parts_per_scene']}, "
                f"error median {num(p['median_t_err_mm'], 'mm')} / {num(p['median_r_err_deg'], 'deg')} "
                f"(p90 {num(p['p90_t_err_mm'], 'mm')} / {num(p['p90_r_err_deg'], 'deg')}), "
                f"{p['median_seconds'] * 1e3:.0f} ms -> {p['figure']}")
    lines = [f"{res['part']}: {ext} mm, watertight, {m['volume_cm3']:.2f} cm^3, {m['triangles']} triangles",
             f"symmetry: {m['symmetry']}",
             "stable resting poses: " + ", ".join(
                 f"{sp['probability']:.2f} (down {tuple(sp['down_axis'])})" for sp in m["stable_poses"]),
             f"grasp database: {g['entries']} grasps, stability {g['stability_min']:.3f}.."
             f"{g['stability_max']:.3f} -> {g['figure']}",
             test, f"verdict: {res['verdict']}"]
    lines += [f"  {q['problem']}: {q['cause']}\n    fix: {q['fix']}" for q in res["problems"]]
    emit(res, as_json, "\n".join(lines))
    if res["verdict"] == "unusable":
        raise typer.Exit(1)


# --- perception commands (perceive) ----------------------------------------------------------


@app.command("perceive")
def perceive_cmd(
    part: MixPartOpt = None,
    seed: SeedOpt = None,
    views: Annotated[int, typer.Option("--views", "-k", help="Views captured in turn (planned as the "
                                       "Picker plans them) and merged.")] = 1,
    layout: LayoutOpt = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Folder for hypotheses.json, "
                                             "segments.png and grid.png.")] = None,
    recorded: Annotated[Path | None, typer.Option("--recorded", "-r", help="Perceive a recorded frame "
                                                  "instead: a folder with depth.png (or depth.npy) and "
                                                  "camera.json, e.g. from 'binpick scene'.")] = None,
    config: ConfigOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Perceive a seeded simulated scene (or a recorded frame): segments, poses, grid; scored
    against ground truth where there is one."""
    from binpick.experiments.perceive import perceive_recorded, perceive_scene
    from binpick.io.paths import check_out_dir
    from binpick.mix import bin_mix

    if out is not None:
        out = check_out_dir(out)  # created once the inputs are valid: a refusal leaves no folder
    if views < 1:
        raise BinPickError(f"--views must be >= 1 (got {views})")
    cfg, spec = _part_or_mix(get_config(config, seed, **_layout(layout)), part)
    the_part = bin_mix(cfg, spec)
    if recorded is not None:
        res = perceive_recorded(cfg, the_part, recorded, out)
        if out is not None:
            res["out"] = str(out)
    else:
        res = perceive_scene(cfg, the_part, views, out)
    err = ("no ground truth to score against" if res["parts"] is None else
           "none matched the ground truth" if res["median_t_err_mm"] is None else
           f"median error {res['median_t_err_mm']:.2f} mm / {res['median_r_err_deg']:.2f} deg")
    ident = res.get("identification")
    kinds = ("" if ident is None else
             f"; kind right for {ident['right']} of {ident['right'] + ident['wrong']} matched parts")
    human = (f"{res['detected']}/{res['parts'] or '?'} parts detected ({res['posed']} poses of "
             f"{res['segments']} segments; perception.max_objects = {res['max_objects']} first, the rest "
             f"posed after), {err}{kinds}, {res['seconds'] * 1e3:.0f} ms"
             + (f"; wrote {res['out']}" if "out" in res else ""))
    res.pop("out", None)
    emit(res, as_json, human)


@app.command("plan")
def plan_cmd(
    frame: Annotated[list[Path] | None, typer.Option("--frame", "-f", help="Frame folder (depth.png|npy|"
                                                     "tiff + camera.json); repeat to merge views in order.")
                     ] = None,
    bag: Annotated[Path | None, typer.Option("--bag", help="ROS 2 bag folder (sqlite3 or MCAP): every "
                                             "depth image in it, in order.")] = None,
    depth_topic: Annotated[str | None, typer.Option("--depth-topic", help="Image topic (16UC1 mm or "
                                                    "32FC1 m) or PointCloud2 topic in --bag (default: the "
                                                    "only one).")] = None,
    info_topic: Annotated[str | None, typer.Option("--info-topic", help="CameraInfo topic in --bag "
                                                   "(default: the only one).")] = None,
    camera_pose: Annotated[Path | None, typer.Option("--camera-pose", help="JSON with T_world_cam (4x4 or "
                                                     "x y z qx qy qz qw), or the sensing arm's joints (and "
                                                     "T_flange_cam), for --bag or --bop, instead of /tf or "
                                                     "cam_R_w2c.")] = None,
    world_frame: Annotated[str | None, typer.Option("--world-frame", help="The bin's /tf frame in --bag "
                                                    "(default: world).")] = None,
    index: Annotated[list[int] | None, typer.Option("--index", help="Only the K-th image of --bag (0 = "
                                                    "first; repeat to merge several in order).")] = None,
    at: Annotated[float | None, typer.Option("--at", help="Only the image of --bag nearest this time (s, "
                                             "the bag's clock).")] = None,
    bop: Annotated[Path | None, typer.Option("--bop", help="BOP dataset (or split) folder.")] = None,
    scene_id: Annotated[int | None, typer.Option("--scene-id", help="BOP scene id (with --bop).")] = None,
    im_id: Annotated[int | None, typer.Option("--im-id", help="BOP image id (with --bop).")] = None,
    part: PartOpt = "rect",
    model: Annotated[Path | None, typer.Option("--model", help="Discriminator (.skops, 'binpick train'); "
                                               "none: the naive policy.")] = None,
    state: Annotated[Path | None, typer.Option("--state", help="Picker state (.npz) loaded if it exists and "
                                               "saved after planning: call once per pick.")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Folder for plan.json and the grasp "
                                             "figures.")] = None,
    learn: Annotated[Path | None, typer.Option("--learn", help="Online-learning store folder: plan with its "
                                               "latest forest (naive until it has one); report the outcome "
                                               "with 'binpick outcome --learn'.")] = None,
    config: ConfigOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Plan one grasp on recorded frames (the Picker's planning round; nothing is executed)."""
    from binpick.io.paths import check_out_dir
    from binpick.parts import get_part

    sources = [n for n, v in (("--frame", frame), ("--bag", bag), ("--bop", bop)) if v]
    if len(sources) != 1:
        raise BinPickError("give exactly one input: --frame DIR (repeatable), --bag FILE or --bop DIR"
                           + (f" (got {', '.join(sources)})" if sources else ""))
    if bag is None and (depth_topic or info_topic or world_frame or index or at is not None):
        raise BinPickError("--depth-topic, --info-topic, --world-frame, --index and --at go with --bag")
    if bop is None and (scene_id is not None or im_id is not None):
        raise BinPickError("--scene-id and --im-id go with --bop")
    if bop is not None and (scene_id is None or im_id is None):
        raise BinPickError("--bop needs --scene-id K and --im-id J")
    if frame and camera_pose is not None:
        raise BinPickError("--camera-pose goes with --bag or --bop (a frame folder's camera.json has "
                           "the pose)")
    if camera_pose is not None and world_frame:
        raise BinPickError("--world-frame selects the /tf chain; with --camera-pose it would be ignored")
    if out is not None:
        check_out_dir(out)
    if state is not None and state.exists() and not state.is_file():
        raise BinPickError(f"--state {state} is not a file")
    cfg = one_kind_config("binpick plan", config)
    p = get_part(part)
    pose = None
    if camera_pose is not None:
        from binpick.io.bag import read_camera_pose

        pose = read_camera_pose(camera_pose, cfg)
    if frame:
        from binpick.io.frames import load_frame_dir

        frames = [load_frame_dir(f, cfg.bin, cfg) for f in frame]
        names = [str(f) for f in frame]
    elif bag is not None:
        from binpick.io.bag import read_bag, select_frames
        from binpick.io.frames import check_against_bin, check_depth

        got = select_frames(read_bag(bag, depth_topic, info_topic, pose, world_frame or "world",
                                     cfg.io.tf_max_age), index or None, at)
        frames = list(got.frames)
        names = [f"bag {bag} image {k}" for k in (index or range(len(frames)))] if at is None \
            else [f"bag {bag} image at {got.stamps[0] / 1e9:.3f} s"]
        for fr, name in zip(frames, names, strict=True):
            check_depth(fr.depth, name)
            check_against_bin(fr, cfg.bin, name)
    else:
        from binpick.io.bop import load_bop_frame

        assert bop is not None and scene_id is not None and im_id is not None
        frames = [load_bop_frame(bop, scene_id, im_id, pose, cfg.bin)]
        names = [f"BOP {bop} scene {scene_id} image {im_id}"]
    from binpick.io.plan import run_plan
    from binpick.perception.guard import guard_frame

    for fr, name in zip(frames, names, strict=True):  # before the set-up: a wrong camera model fails fast
        guard_frame(fr, cfg, name)

    if learn is not None and model is not None:
        raise BinPickError("--learn plans with its store's own forest: give --model or --learn, not both")
    if learn is not None and learn.exists() and not learn.is_dir():
        raise BinPickError(f"--learn {learn} exists and is not a folder")
    doc = run_plan(cfg, p, frames, model, state, out, t_start=process_start(), learn=learn)
    g = doc["grasp"]
    if g is None:
        human = f"no feasible grasp ({doc['detected']} parts seen in {doc['frames']} frame(s))"
    else:
        s_txt = "-" if g["S"] is None else f"{g['S']:.2f}"
        label = "predicted success" if g["predicted_success"] else "predicted FAILURE"
        tcp = ", ".join(f"{x:.3f}" for x in np.asarray(g["T_world_tcp"])[:3, 3])
        human = (f"pick {doc['pick']}: grasp at ({tcp}) m, opening {g['opening'] * 1000:.1f} mm, S {s_txt}, "
                 f"n_b {g['n_b']}, score {g['score']:.3f}: {label} ({doc['detected']} parts seen, "
                 f"{doc['frames']} frame(s); plan {doc['timings']['plan_s']:.2f} s)")
    if doc["next_sensor_pose"] is not None:
        human += "\nnext sensor pose (T_world_cam): " + json.dumps(doc["next_sensor_pose"])
    if "out" in doc:
        human += f"\nwrote {doc['out']}/plan.json and figures"
    if "learning" in doc:
        lr = doc["learning"]
        human += f"\nonline learning: model v{lr['model_version']} ({lr['mode']}, {lr['samples']} rows)"
    emit(doc, as_json, human)


@app.command("outcome")
def outcome_cmd(
    result: Annotated[str, typer.Argument(help="What the executed grasp did: success or failure.")],
    state: Annotated[Path, typer.Option("--state", help="The state file 'binpick plan --state' wrote.")],
    learn: Annotated[Path | None, typer.Option("--learn", help="Online-learning store folder: append the "
                                               "grasp and its outcome, refit when learning.refit_every is "
                                               "due.")] = None,
    part: PartOpt = "rect",
    config: ConfigOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Report the outcome of the grasp 'binpick plan --state' proposed last: a failed grasp is not
    proposed again in this bin; with --learn it is the store's next training row."""
    from binpick.io.state import check_state, record_outcome

    if result not in ("success", "failure"):
        raise BinPickError(f"the outcome must be success or failure (got {result!r})")
    learner = None
    if learn is not None:  # checked before the state changes: a wrong part or config stops here
        from binpick.learning import OnlineLearner
        from binpick.parts import get_part

        cfg, p = one_kind_config("binpick outcome", config), get_part(part)
        check_state(state, cfg, p)
        learner = OnlineLearner(cfg, p, learn, None, None, background=False)
    doc = record_outcome(state, result == "success")
    human = f"recorded {result} in {state}; {doc['failed_grasps']} failed grasp(s) remembered"
    if learner is not None:
        info = doc["pending"]
        if not info.get("feature"):
            raise BinPickError(f"the grasp in {state} has no feature to learn from (planned by an older "
                               "binpick): plan again with 'binpick plan --state'")
        row = learner.observe(np.asarray(doc["grasp"]), result == "success", feature=info["feature"],
                              version=info.get("model_version"),
                              extras={"mode": info.get("mode", "unknown")})
        v = learner.current
        doc["learning"] = {"store": str(learn), "row": row, "model_version": v.version,
                           "mode": learner.mode(v), "trusted": v.trusted, "refits_failed": learner.log.failed}
        human += f"; row {row} of {learn}, model v{v.version} ({learner.mode(v)})"
    emit(doc, as_json, human)


# --- the service (serve) ---------------------------------------------------------------------


@app.command("serve")
def serve_cmd(
    host: Annotated[str, typer.Option("--host", help="Address to bind (default: localhost only).")
                    ] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="TCP port.")] = 8000,
    model: Annotated[Path | None, typer.Option("--model", help="Discriminator (.skops) for 'learned' cells; "
                                               "none: cells plan with the naive policy.")] = None,
    learn: Annotated[Path | None, typer.Option("--learn", help="Online-learning stores: 'online' cells (the "
                                               "default with it) learn from every reported outcome.")] = None,
    token_file: Annotated[Path | None, typer.Option("--token-file", help="File holding the service token, "
                                                    "readable by its owner only (default: STATE_DIR/token).")
                          ] = None,
    state_dir: Annotated[Path, typer.Option("--state-dir", help="Folder for every cell's state (restored at "
                                            "start).")] = Path("serve-state"),
    workers: Annotated[int | None, typer.Option("--workers", "-w", help="Planning threads (default: the "
                                                "cores).")] = None,
    max_cells: Annotated[int, typer.Option("--max-cells", help="Cells at most.")] = 16,
    max_frames: Annotated[int, typer.Option("--max-frames", help="Frames a cell holds before a plan.")] = 8,
    max_body_mib: Annotated[float, typer.Option("--max-body-mib", help="Request body cap, MiB.")] = 16.0,
    idle_hours: Annotated[float, typer.Option("--idle-hours", help="A cell without a request for this long "
                                              "is removed (0: never).")] = 24.0,
    ssl_certfile: Annotated[Path | None, typer.Option("--ssl-certfile", help="TLS certificate (PEM): serve "
                                                      "HTTPS.")] = None,
    ssl_keyfile: Annotated[Path | None, typer.Option("--ssl-keyfile", help="TLS private key (PEM) of "
                                                     "--ssl-certfile.")] = None,
    config: ConfigOpt = None,
) -> None:
    """Run the planner as an HTTP service (cells, frames, plans, outcomes; operator page at /)."""
    from binpick.serve import require_serve

    require_serve()
    from binpick.serve.security import read_token_file

    if not 0 < port < 65536:
        raise BinPickError(f"--port must be in 1..65535 (got {port})")
    if workers is not None and workers < 1:
        raise BinPickError(f"--workers must be >= 1 (got {workers})")
    if max_cells < 1 or max_frames < 1 or not max_body_mib > 0:
        raise BinPickError(f"--max-cells and --max-frames must be >= 1 and --max-body-mib > 0 "
                           f"(got {max_cells}, {max_frames}, {max_body_mib})")
    if model is not None and not model.is_file():
        raise BinPickError(f"model file not found: {model}")
    if learn is not None and learn.exists() and not learn.is_dir():
        raise BinPickError(f"--learn {learn} exists and is not a folder")
    if state_dir.exists() and not state_dir.is_dir():
        raise BinPickError(f"--state-dir {state_dir} exists and is not a folder")
    if not idle_hours >= 0:
        raise BinPickError(f"--idle-hours must be >= 0 (got {idle_hours})")
    if (ssl_certfile is None) != (ssl_keyfile is None):
        raise BinPickError("--ssl-certfile and --ssl-keyfile go together")
    for tls in (ssl_certfile, ssl_keyfile):
        if tls is not None and not tls.is_file():
            raise BinPickError(f"TLS file not found: {tls}")
    token = read_token_file(token_file if token_file is not None else state_dir / "token")
    cfg = one_kind_config("binpick serve", config)
    import uvicorn

    from binpick.serve.app import ServeSettings, create_app
    from binpick.serve.cells import private_dir
    from binpick.serve.security import plain_http_warning

    os.umask(0o077)  # every file the service writes is its owner's only (state 0600, folders 0700)
    private_dir(state_dir)
    settings = ServeSettings(cfg, token, state_dir, model, workers, int(max_body_mib * 2**20), max_cells,
                             max_frames, idle_hours, learn)
    scheme = "https" if ssl_certfile is not None else "http"
    if scheme == "http" and (warning := plain_http_warning(host)):
        typer.echo(f"binpick serve: warning: {warning}", err=True)
    app_ = create_app(settings)  # reads the stored cells: one made under another config stops here
    typer.echo(f"binpick serve: {scheme}://{host}:{port}/ (state in {state_dir}; operator page at /)",
               err=True)
    uvicorn.run(app_, host=host, port=port, log_level="warning", access_log=False,
                ssl_certfile=None if ssl_certfile is None else str(ssl_certfile),
                ssl_keyfile=None if ssl_keyfile is None else str(ssl_keyfile))


# --- grasping commands (grasps, collect, train) ----------------------------------------------


@app.command("grasps")
def grasps_cmd(part: PartOpt = "rect",
               out: Annotated[Path, typer.Option("--out", "-o", help="Output file, written exactly (npz "
                                                 "format); the figure goes beside it (same stem, .png).")
                              ] = Path("grasps.npz"),
               config: ConfigOpt = None, seed: SeedOpt = None, as_json: JsonOpt = False,
               figure_count: Annotated[int, typer.Option("--figure-count", help="Grasps drawn.")] = 8,
               ) -> None:
    """Build (or load from the cache) the part's grasp database; write it and a PNG figure."""
    from binpick.grasping.database import load_or_build
    from binpick.grasping.figures import plot_grasps
    from binpick.io.paths import figure_beside, out_file
    from binpick.parts import get_part

    out = out_file(out)
    cfg = get_config(config)
    if seed is not None:
        cfg = get_config(config, **{"grasping.database_seed": seed})
    p = get_part(part)
    db = load_or_build(p, cfg.hand, cfg.grasping)
    out_path = db.save(out)
    fig = plot_grasps(p, db, cfg.hand, figure_beside(out_path), n=figure_count)
    top_down = int(np.sum(db.T_obj_tcp[:, 2, 2] <= -np.cos(np.radians(45.0))))
    res = {"part": p.name, "entries": len(db), "path": str(out_path), "figure": str(fig), "key": db.key,
           "stability_min": float(db.stability.min()), "stability_max": float(db.stability.max()),
           "top_down": top_down}
    emit(res, as_json, f"{p.name}: {len(db)} grasps (index {res['stability_min']:.3f}.."
                       f"{res['stability_max']:.3f}, {top_down} within 45 deg of the part's -z) -> "
                       f"{out_path}, {fig}")


@app.command("train")
def train_cmd(runs: Annotated[list[Path], typer.Argument(help="Run folders holding trials.sqlite.")],
              out: Annotated[Path, typer.Option("--out", "-o", help="Model file (.skops).")],
              classifier: Annotated[str | None, typer.Option("--classifier", help="rf, gbdt or svm.")] = None,
              folds: Annotated[int, typer.Option("--folds", help="Cross-validation folds.")] = 5,
              allow_degenerate: Annotated[bool, typer.Option(
                  "--allow-degenerate", help="Train even when one outcome is too rare to learn from "
                  "(fewer than max(5, 15 %) of the trials), with a warning.")] = False,
              config: ConfigOpt = None, seed: SeedOpt = None, as_json: JsonOpt = False) -> None:
    """Train the discriminator on collected trials; report stratified k-fold accuracy. A set whose
    rarer outcome is below max(5, 15 %) of the trials is refused (--allow-degenerate)."""
    from binpick.experiments.training import train_from_runs
    from binpick.io.paths import out_file

    out = out_file(out)
    if classifier is not None and classifier not in ("rf", "gbdt", "svm"):
        raise BinPickError(f"--classifier must be rf, gbdt or svm (got {classifier!r})")
    if folds < 2:
        raise BinPickError(f"--folds must be >= 2 (got {folds})")
    cfg = one_kind_config("binpick train", config, seed)
    res = train_from_runs(list(runs), out, cfg, classifier, folds, allow_degenerate=allow_degenerate)
    if "warning" in res:
        typer.echo(f"warning: {res['warning']}", err=True)
    emit(res, as_json, f"{res['part']}: {res['classifier']} on {res['samples']} trials ({res['successes']} "
                       f"successes), {res['folds']}-fold accuracy {res['cv_accuracy']:.3f} -> {res['model']}")


@app.command("collect")
def collect_cmd(part: PartOpt = "rect",
                trials: Annotated[int, typer.Option("--trials", "-n", help="Number of trials.")] = 150,
                out: Annotated[Path, typer.Option("--out", "-o", help="Run folder.")] = Path("runs/collect"),
                workers: Annotated[int, typer.Option("--workers", "-w", help="Trial processes.")] = 1,
                layout: LayoutOpt = None,
                config: ConfigOpt = None, seed: SeedOpt = None, as_json: JsonOpt = False) -> None:
    """Collect naive-policy pick trials (the paper's training data) into RUN/trials.sqlite.

    Trial k uses seed SEED + k; rows are committed as they finish and a rerun resumes."""
    from binpick.experiments.collect import collect
    from binpick.io.paths import check_out_dir
    from binpick.parts import get_part

    check_out_dir(out)
    cfg = one_kind_config("binpick collect", config, seed, **_layout(layout))
    get_part(part)  # fail early on an unknown part or a broken mesh
    with trial_progress("collect", trials) as on_trial:
        try:
            summary = collect(cfg, part, trials, cfg.seed, out, workers, on_trial)
        except KeyboardInterrupt:
            _fail(f"interrupted: the trials finished so far are committed in {out}/trials.sqlite; "
                  "rerun the same command to resume", 130)
    res = summary.as_dict()
    emit(res, as_json, f"{res['run']}: {res['trials']} trials ({res['new']} new), {res['valid']} valid, "
                       f"{res['successes']} successes ({res['success_rate']:.0%}) in {res['seconds']:.1f} s")


@app.command("shift")
def shift_cmd(
    part: PartOpt = "rect",
    bins: Annotated[int, typer.Option("--bins", "-b", help="Seeded bins to clear in a row (seeds SEED "
                                      "..).")] = 5,
    initial_trials: Annotated[int | None, typer.Option("--initial-trials", help="Naive picks before the "
                                                       "first forest (default: config "
                                                       "learning.initial_trials).")] = None,
    layout: LayoutOpt = None,
    offline: Annotated[str, typer.Option("--offline", help="Naive trials of each offline forest measured "
                                         "on the same bins, comma-separated; 'none' for none.")] = "40,150",
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Run folder (default: "
                                             "RUNS/shift-<time>/); rerun to resume.")] = None,
    runs: Annotated[Path, typer.Option("--runs", help="Parent of the default run folder.")] = Path("runs"),
    workers: Annotated[int, typer.Option("--workers", "-w", help="Processes for the offline forests' "
                                         "naive trials.")] = 1,
    config: ConfigOpt = None,
    seed: SeedOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Clear N seeded bins with one Picker that learns from every pick (naive cold start, then the
    forest refitted as it goes), against offline forests on the same bins; writes curve.png."""
    import time as _time

    from binpick.experiments.shift import run_shift
    from binpick.io.paths import check_out_dir
    from binpick.parts import get_part

    if initial_trials is not None and initial_trials < 0:
        raise BinPickError(f"--initial-trials must be >= 0 (got {initial_trials})")
    if workers < 1:
        raise BinPickError(f"--workers must be >= 1 (got {workers})")
    try:
        sizes = () if offline.strip().lower() == "none" else \
            tuple(int(x) for x in offline.split(",") if x.strip())
    except ValueError:
        raise BinPickError(f"--offline takes naive-trial counts like 40,150 or 'none' (got {offline!r})") \
            from None
    overrides = {**_layout(layout),
                 **({} if initial_trials is None else {"learning.initial_trials": initial_trials})}
    cfg = one_kind_config("binpick shift", config, seed, **overrides)
    get_part(part)  # fail early on an unknown part or a broken mesh
    if out is None:
        out = runs / f"shift-{_time.strftime('%Y%m%d-%H%M%S', _time.gmtime())}"
    check_out_dir(out)
    try:
        with shift_table(bins) as on_line:
            s = run_shift(cfg, part, bins, out, offline=sizes, workers=workers, on_line=on_line,
                          on_stage=lambda text: typer.echo(f"shift: {text}", err=True))
    except KeyboardInterrupt:
        _fail(f"interrupted: every finished pick is in {out}/picks.jsonl and the learner's rows in "
              f"{out}/store; rerun the same command to resume", 130)
    off = "; ".join(f"{k} {o['success_rate']:.1%} (+{o['training']['failures']} training failures)"
                    for k, o in s["offline"].items() if o["success_rate"] is not None)
    rate = "-" if s["success_rate"] is None else f"{s['success_rate']:.1%}"
    last = "-" if s["success_last_50"] is None else f"{s['success_last_50']:.1%}"
    human = (f"online: {s['successes']}/{s['attempts']} attempts ({rate}), last 50 {last}, "
             f"{s['refits']} refits, {s['failures']} failures in all" + (f"; {off}" if off else "") +
             f"\nwrote {s['out']}/: curve.png, summary.json, picks.jsonl, store/")
    emit(s, as_json, human)


@contextlib.contextmanager
def shift_table(bins: int) -> Iterator[Callable[[dict[str, Any], dict[str, Any]], None]]:
    """A live table on stderr, one row per policy of the shift; yields ``on_line(line, tallies)``."""
    from rich.console import Console
    from rich.live import Live
    from rich.table import Table

    def table(tallies: dict[str, Any]) -> Table:
        t = Table(title=f"shift: {bins} bins", title_justify="left")
        for col in ("policy", "bins", "picks", "attempts", "success", "last 20", "model", "mode", "last"):
            t.add_column(col, justify="left" if col in ("policy", "mode", "last") else "right")
        for name, x in tallies.items():
            rate = "-" if x.rate is None else f"{x.rate:.1%}"
            win = "-" if x.last_window is None else f"{x.last_window:.0%}"
            t.add_row(name, f"{x.bins}/{bins}", str(x.picks), str(x.attempts), rate, win,
                      "-" if x.version is None else f"v{x.version}", x.mode or "-", x.last or "-")
        return t

    with Live(Table(), console=Console(stderr=True), auto_refresh=False) as live:
        def on_line(line: dict[str, Any], tallies: dict[str, Any]) -> None:
            live.update(table(tallies), refresh=True)

        yield on_line


@app.command("reproduce")
def reproduce_cmd(
    quick: Annotated[bool, typer.Option("--quick", help="Reduced sizes (40 training trials, 20 "
                                        "predicted successes per part, a shorter curve).")] = False,
    out: Annotated[Path, typer.Option("--out", "-o", help="Run folder (trials.sqlite, summary.json, "
                                      "report.md, figures/); rerun to resume.")] = Path("runs/reproduce"),
    workers: Annotated[int | None, typer.Option("--workers", "-w", help="Trial processes (local) or Ray "
                                                "CPUs (local Ray); default: the cores.")] = None,
    backend: Annotated[str, typer.Option("--backend", help="local (process pool) or ray.")] = "local",
    ray_address: Annotated[str | None, typer.Option("--ray-address", help="Ray cluster to join "
                                                    "(default: start a local Ray).")] = None,
    parts: Annotated[str, typer.Option("--parts", help="Comma-separated parts.")] = "rect,cyl",
    regime: Annotated[str, typer.Option("--regime", help="paper (the paper's tray) or pile (30 parts "
                                        "piled in the deep tote: 3 views against 1).")] = "paper",
    seed: SeedOpt = None,
    config: ConfigOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Every experiment of the paper (training data, accuracy curve, picking tables, pose-time
    table) plus ablations and a views curve, beside the paper's numbers, into --out."""
    from binpick.experiments.reproduce import RunOptions, parse_parts, regime_config, reproduce
    from binpick.experiments.runner import check_backend, default_workers

    cfg = regime_config(one_kind_config("binpick reproduce", config, seed), regime)
    if workers is not None and workers < 1:
        raise BinPickError(f"--workers must be >= 1 (got {workers})")
    check_backend(backend, workers or default_workers(), ray_address)
    opts = RunOptions(out=out, parts=parse_parts(parts), backend=backend, workers=workers or 0,
                      ray_address=ray_address, quick=quick, regime=regime)
    try:
        with stage_progress() as on_stage:
            s = reproduce(cfg, opts, progress=on_stage)
    except KeyboardInterrupt:
        _fail(f"interrupted: every finished trial is committed in {out}/trials.sqlite; rerun the same "
              "command to resume", 130)
    lines = []
    for name, r in s["parts"].items():
        k = r["picking"]
        lines.append(f"{name}: naive {r['regime']['naive_success_rate']:.0%}, "
                     f"saturation n={r['saturation_n']}, "
                     f"picking precision {k['precision']:.2f} recall {k['recall']:.2f} F {k['f_value']:.2f}")
    lines.append(f"wrote {out}/summary.json, report.md, figures/ in {s['wall_seconds']:.0f} s")
    emit(s, as_json, "\n".join(lines))


@contextlib.contextmanager
def stage_progress() -> Iterator[Callable[[str, int, int], None]]:
    """A progress bar per stage on stderr with an ETA; yields ``on_stage(stage, done, total)``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), console=Console(stderr=True)) as bar:
        tasks: dict[str, Any] = {}

        def on_stage(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total)
            bar.update(tasks[stage], completed=done, total=total)

        yield on_stage


@contextlib.contextmanager
def trial_progress(label: str, total: int) -> Iterator[Callable[[Any, int, int], None]]:
    """A progress bar on stderr with the running success rate; yields ``on_trial(rec, done, total)``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn(f"[bold]{label}[/] {{task.description}}"), BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), console=Console(stderr=True)) as bar:
        task = bar.add_task("", total=total)
        stats = {"ok": 0, "valid": 0}

        def on_trial(rec: Any, done: int, total: int) -> None:
            stats["valid"] += rec.valid
            stats["ok"] += rec.valid and rec.success
            rate = stats["ok"] / stats["valid"] if stats["valid"] else 0.0
            desc = f"success {stats['ok']}/{stats['valid']} ({rate:.0%})"
            bar.update(task, completed=done, description=desc)

        yield on_trial


# --- end of commands -------------------------------------------------------------------------


def _fail(message: str, code: int) -> NoReturn:
    # straight to the real stderr: a progress display may still hold the console's proxy
    sys.stderr = sys.__stderr__
    print(message, file=sys.stderr, flush=True)
    sys.exit(code)


def main() -> None:
    """Console entry point: run the app; BinPickError (or OSError) -> message and exit code 2.

    Typer turns Ctrl-C into a silent exit 130; long commands (collect) catch it themselves to say
    what was kept.
    """
    try:
        app()
    except BinPickError as exc:
        _fail(f"error: {exc}", 2)
    except OSError as exc:  # unwritable output folder, disk full, ...
        _fail(f"error: {exc}", 2)


if __name__ == "__main__":  # pragma: no cover
    main()
