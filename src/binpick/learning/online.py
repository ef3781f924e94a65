"""The online learner: every executed pick is a training row, the forest is refitted as they come.

One :class:`OnlineLearner` is at once the Picker's policy (:meth:`OnlineLearner.plan`, the
:class:`~binpick.grasping.policy.Policy` protocol) and the listener of its outcomes
(:meth:`OnlineLearner.observe`, called from :meth:`binpick.picking.Picker.report_outcome`):

1. **Cold start.** Until ``learning.initial_trials`` picks are stored and a fit has both outcomes,
   the naive policy picks (highest stability index, the paper's training-data policy).
2. **Every executed pick** is appended to the part's trial store (``DIR/trials.sqlite``, the file
   ``binpick collect`` writes, table of experiment ``online``): the chosen grasp's feature,
   ``n_b``, stability, outcome, the forest's ``S`` of it (``predicted_s``, the whole forest of the
   version that chose it, whatever exploration drew), and in ``extras`` the ``model_version``
   that chose it (0: the naive policy), the ``mode`` ("naive", "explore", "learned") and the
   ``S_used`` the walk ranked it by.
3. **Refits** run every ``learning.refit_every`` stored picks in a background worker process,
   ``learning.refit_nice`` nicer than the planner (one per process and niceness, shared by its
   learners, started with the first): a planning round never waits for one, and does not share
   the interpreter lock with it either (a refit in a thread of the planning process delayed a
   round by 23 ms at the median with 20 trees, ``benchmarks/online.py --smoke``); while a policy
   walk runs the worker is stopped (``learning.pause_refit``, :func:`paused_refits`). The worker
   reads the rows from the store, fits a fresh forest (a random forest's ``warm_start`` only
   adds trees, the old ones never see the new rows, so every refit is a full fit), saves it
   (``DIR/models/online-v<k>.skops``) and hands it back; the learner swaps the new
   :class:`ModelVersion` in with one assignment: a round reads the current version once and
   plans with it throughout. A fit that cannot be made (the rows hold one outcome only), or a
   worker that fails, keeps the model in use.
4. **Exploration** until the forest is *trusted*: at least ``learning.trust_min_samples`` rows and
   an out-of-bag error at the success threshold of at most ``learning.trust_oob_error``. Untrusted,
   with ``learning.exploration = "thompson"`` every planning round scores with the mean vote of
   ``learning.thompson_trees`` trees drawn at random (:meth:`Discriminator.sample`): each tree grew
   on its own bootstrap sample, so the draw is a sample of what the rows allow and spreads where
   the trees disagree; a grasp the forest is unsure of gets tried now and then, so the forest sees
   its own uncertain cases. Trusted (or ``"greedy"``): the whole forest, the paper's ``S``.

**Selection bias.** A forest that picks its own training rows sees mostly predicted successes. The
learner keeps every row, the naive cold-start rows (an unbiased sample of the naive policy's
choices) among them, and adds the rows of ``binpick collect`` found in the same store; with
``learning.max_outcome_share < 1`` an outcome holding more than that share of the rows is weighted
down to it. Calibration is measured, not assumed: every learned row keeps the ``S`` the forest gave
it before its outcome was known, so :func:`calibration` gives the prequential Brier score and
reliability curve of any window of picks, and each version its out-of-bag Brier score.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
import warnings
from collections.abc import Iterator
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from binpick.config import Config, config_hash
from binpick.errors import ConfigError, DataError
from binpick.experiments.store import TrialRecord, TrialStore
from binpick.geometry import FloatArray
from binpick.grasping.candidates import Feasibility
from binpick.grasping.database import GraspDatabase
from binpick.grasping.discriminator import Discriminator, make_estimator
from binpick.grasping.policy import LearnedPolicy, NaivePolicy, PlanningState, PlanResult, ScoredGrasp
from binpick.grasping.swept import FeatureParams
from binpick.parts import Part

Mode = Literal["naive", "explore", "learned"]
EXPERIMENT = "online"  # the store's table of the learner's rows (collect's own stay in "trials")
MATCH_M = 1e-6  # (ours) a reported TCP pose within this of a chosen grasp's is that grasp
# a forest of few rows: some rows get no out-of-bag vote (left out of the OOB error) and 70 % of a
# handful is a small bootstrap; both expected while the learner starts (filters, not a
# catch_warnings in the refit thread: that would swap the filters under the planning thread)
warnings.filterwarnings("ignore", message="Some inputs do not have OOB scores", category=UserWarning)
warnings.filterwarnings("ignore", message="Using the fractional value max_samples", category=UserWarning)


@dataclass(frozen=True)
class ModelVersion:
    """One fitted forest (or none: version 0, the naive policy) and what it was fitted on.

    samples / successes: training rows; oob_error: out-of-bag misclassification at the success
    threshold, oob_brier: out-of-bag Brier score (None: too few rows had an out-of-bag vote);
    trusted: exploration is off with it (module doc); fit_s: seconds of the fit."""

    version: int
    model: Discriminator | None = None
    samples: int = 0
    successes: int = 0
    oob_error: float | None = None
    oob_brier: float | None = None
    trusted: bool = False
    fit_s: float = 0.0
    rows: int = 0  # stored picks when the fit started

    def as_dict(self) -> dict[str, Any]:
        return {"version": self.version, "samples": self.samples, "successes": self.successes,
                "oob_error": None if self.oob_error is None else round(self.oob_error, 4),
                "oob_brier": None if self.oob_brier is None else round(self.oob_brier, 4),
                "trusted": self.trusted, "fit_s": round(self.fit_s, 3), "rows": self.rows}


@dataclass(frozen=True)
class Chosen:
    """A grasp a planning round chose, with the version and mode that chose it."""

    grasp: ScoredGrasp
    version: ModelVersion
    mode: Mode


def outcome_weights(y: ArrayLike, max_share: float) -> FloatArray:
    """``(n,)`` sample weights: ones, except that when one outcome holds more than ``max_share`` of
    ``y (n,)`` its rows weigh so that their weighted share is ``max_share`` exactly."""
    y = np.asarray(y).astype(np.int64).reshape(-1)
    w = np.ones(len(y))
    n1 = int(y.sum())
    n0 = len(y) - n1
    major = 1 if n1 >= n0 else 0
    n_major, n_minor = max(n1, n0), min(n1, n0)
    if not len(y) or n_minor == 0 or n_major / len(y) <= max_share:
        return w
    w[y == major] = max_share / (1.0 - max_share) * n_minor / n_major
    return w


def fit_version(X: ArrayLike, y: ArrayLike, cfg: Config, fp: FeatureParams, part: str, version: int,
                rows: int = 0) -> ModelVersion | None:
    """A forest fitted on ``X (n, b_y*b_z)`` / ``y (n,)`` with its out-of-bag error and Brier score
    (module doc), as version ``version``; None when ``y`` holds one outcome only."""
    y = np.asarray(y).astype(np.int64).reshape(-1)
    X = np.asarray(X, dtype=np.float64).reshape(len(y), -1) if len(y) else np.zeros((0, fp.size))
    if len(y) == 0 or len(np.unique(y)) < 2:
        return None
    t0 = time.perf_counter()
    est = make_estimator(cfg.discriminator, seed=(cfg.seed * 7919 + version) % 2**31, kind="rf")
    est.set_params(oob_score=True)
    est.fit(X, y, sample_weight=outcome_weights(y, cfg.learning.max_outcome_share))
    col = int(np.flatnonzero(est.classes_ == 1)[0])
    p = np.asarray(est.oob_decision_function_)[:, col]
    ok = np.isfinite(p)
    err = brier = None
    if ok.sum() >= 2:
        err = float(np.mean((p[ok] >= cfg.discriminator.success_threshold) != (y[ok] == 1)))
        brier = float(np.mean((p[ok] - y[ok]) ** 2))
    lc = cfg.learning
    trusted = len(y) >= lc.trust_min_samples and err is not None and err <= lc.trust_oob_error
    import sklearn

    import binpick

    meta = {"format": 1, "kind": "rf", "part": part, "samples": len(y), "successes": int(y.sum()),
            "feature_params": fp.as_dict(), "binpick_version": getattr(binpick, "__version__", "0"),
            "sklearn_version": sklearn.__version__, "online_version": version, "oob_error": err,
            "oob_brier": brier, "trusted": trusted, "rows": rows}
    return ModelVersion(version, Discriminator(est, meta), len(y), int(y.sum()), err, brier, trusted,
                        time.perf_counter() - t0, rows)


def _worker_init(nice: int) -> None:
    """The refit process: ``nice`` more than the planner's niceness, one thread for BLAS/OpenMP,
    Ctrl-C left to the parent (which stops it); the libraries a refit needs imported at once."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    with contextlib.suppress(AttributeError, OSError):
        os.nice(int(nice))
    import sklearn.ensemble  # noqa: F401
    import skops.io  # noqa: F401


def _ready() -> bool:
    return True


_POOL: dict[int, Any] = {}  # the refit workers of this process by niceness, shared by its learners


class _Pause:
    """Policy walks in progress that hold the refit worker stopped (any thread of the process)."""

    depth = 0
    lock = threading.Lock()


@contextlib.contextmanager
def paused_refits() -> Iterator[None]:
    """The refit worker stopped (SIGSTOP) for the duration, continued (SIGCONT) when the last of
    the overlapping callers leaves (``learning.pause_refit``; POSIX only, else a no-op)."""
    import signal

    stop, cont = getattr(signal, "SIGSTOP", None), getattr(signal, "SIGCONT", None)
    pids = [pid for pool in list(_POOL.values()) for pid in (getattr(pool, "_processes", None) or {})] \
        if stop is not None else []

    def send(sig: Any) -> None:
        for pid in pids:
            with contextlib.suppress(OSError):
                os.kill(pid, sig)

    with _Pause.lock:
        _Pause.depth += 1
        if _Pause.depth == 1:
            send(stop)
    try:
        yield
    finally:
        with _Pause.lock:
            _Pause.depth -= 1
            if _Pause.depth == 0:
                send(cont)


def _pool(nice: int) -> Any:
    """The process' refit worker at ``nice`` above this one (``learning.refit_nice``): one spawned
    process (no MuJoCo/GL state or thread of this one is inherited) per niceness, started with the
    first background learner that asks for it so its imports are done by its first refit; refits of
    several learners queue on it."""
    if nice not in _POOL:
        from concurrent.futures import ProcessPoolExecutor
        from multiprocessing import get_context

        pool = ProcessPoolExecutor(1, mp_context=get_context("spawn"), initializer=_worker_init,
                                   initargs=(nice,))
        pool.submit(_ready)  # start it now, not at the first refit
        _POOL[nice] = pool
    return _POOL[nice]


def bind_store(store_dir: str | Path, cfg: Config, part: Part, fp: FeatureParams) -> int:
    """Tie the learner's table of the store in ``store_dir`` to ``part`` (its name and its mesh's
    fingerprint: an edited mesh or another file of the same name is another part), the config and
    the feature (first time), or check that it is theirs (DataError if not); its stored rows."""
    with TrialStore(store_dir, experiment=EXPERIMENT) as st:
        st.bind(part.name, config_hash(cfg), fp.as_dict(), part.fingerprint)
        return len(st)


def training_rows(store_dir: Path, part: str, fp: FeatureParams,
                  mesh: str | None = None) -> tuple[FloatArray, np.ndarray, int]:
    """``X (n, b_y*b_z)``, ``y (n,)`` of every valid row with a feature in the store of
    ``store_dir`` (the online rows, and ``binpick collect``'s of the same part, mesh fingerprint
    ``mesh`` when both know it, and feature in the same file), and the count of online rows stored."""
    with TrialStore(store_dir, experiment=EXPERIMENT) as st:
        X, y = st.training_data()
        rows = len(st)
    Xs, ys = [X.reshape(len(y), -1) if len(y) else np.zeros((0, fp.size))], [y]
    with TrialStore(store_dir) as st:
        theirs = st.get_meta("mesh")
        if st.get_meta("part") == part and st.feature_params == fp.as_dict() and \
                (mesh is None or theirs is None or theirs == mesh):
            Xc, yc = st.training_data()
            if len(yc):
                Xs.append(Xc)
                ys.append(yc)
    return np.concatenate(Xs), np.concatenate(ys), rows


def load_version(path: Path, fp: FeatureParams, part: str) -> ModelVersion:
    """A saved version (``models/online-v<k>.skops``) with what its metadata says it was fitted on."""
    model = Discriminator.load(path, fp, part)
    m = model.metadata
    return ModelVersion(int(m.get("online_version", 0)), model, int(m["samples"]), int(m["successes"]),
                        m.get("oob_error"), m.get("oob_brier"), bool(m.get("trusted", False)), 0.0,
                        int(m.get("rows", m["samples"])))


def refit_job(store_dir: str, cfg_json: str, part: str, version: int,
              mesh: str | None = None) -> ModelVersion | str:
    """One refit (run in the worker process, or in the caller): read the rows of the store
    (:func:`training_rows` of ``part`` and its mesh fingerprint ``mesh``), fit version ``version``
    (:func:`fit_version`), save it to ``models/``; the version, or why none was made (the rows hold
    one outcome)."""
    import json

    from binpick.config import config_from_dict

    cfg = config_from_dict(json.loads(cfg_json))
    fp = FeatureParams.from_config(cfg.grasping, cfg.hand)
    X, y, rows = training_rows(Path(store_dir), part, fp, mesh)
    new = fit_version(X, y, cfg, fp, part, version, rows)
    if new is None or new.model is None:
        return f"{len(y)} rows, all {'successes' if len(y) and y[0] else 'failures'}"
    models = Path(store_dir) / "models"
    k = claim_version(models, version)
    model = new.model
    if k != version:  # another learner of the same store saved this number first
        model.metadata["online_version"] = k
        new = replace(new, version=k)
    model.save(models / f"{EXPERIMENT}-v{k}.skops")
    return new


def claim_version(models: Path, version: int) -> int:
    """The number the next saved version takes in ``models/``: ``version``, or one past the largest
    saved or claimed there when that is larger; claimed by creating ``.claim-v<k>`` exclusively, so
    learners sharing a store (the cells of ``binpick serve --learn``) never save over each other."""
    import re

    models.mkdir(parents=True, exist_ok=True)
    pattern = re.compile(rf"(?:{EXPERIMENT}-v(\d+)\.skops|\.claim-v(\d+))")
    taken = [int(m.group(1) or m.group(2)) for p in models.iterdir() if (m := pattern.fullmatch(p.name))]
    k = max(version, 1 + max(taken, default=0))
    while True:
        try:
            os.close(os.open(models / f".claim-v{k}", os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
            return k
        except FileExistsError:
            k += 1


@dataclass
class RefitLog:
    """What the refits did: successful ones (``versions``), those that kept the old model."""

    versions: list[dict[str, Any]] = field(default_factory=list)
    failed: int = 0
    last_error: str = ""


class OnlineLearner:
    """The policy that learns from its own picks (module doc).

    store_dir: the part's store folder (``trials.sqlite`` and ``models/``; a ``binpick collect``
    run folder of the same part adds its naive trials). db / feasible: the grasp database and the
    robot's feasibility check the policies walk with (:meth:`attach` takes the Picker's; None for
    a learner that only records outcomes, ``binpick outcome --learn``).
    background: refit in the worker process (False: in the caller, for tests and ``binpick
    outcome``). Call :meth:`close` (or use it as a context manager) at the end. The worker is a
    spawned process: a script with a background learner needs the usual ``if __name__ ==
    "__main__":`` guard.
    Reopening a store resumes: the latest version saved there is loaded as it was (its rows, OOB
    error and trust from its metadata) and the version numbers go on from it; rows but no saved
    version yet are fitted at once, here.
    """

    def __init__(self, cfg: Config, part: Part, store_dir: str | Path, db: GraspDatabase | None,
                 feasible: Feasibility | None, *, use_penalty: bool = True, background: bool = True) -> None:
        if cfg.discriminator.classifier != "rf":
            raise ConfigError(f"online learning needs discriminator.classifier = \"rf\" (its tree votes and "
                              f"out-of-bag error; got {cfg.discriminator.classifier!r})")
        self.cfg, self.part, self.db, self.feasible = cfg, part, db, feasible
        self.use_penalty, self.background = use_penalty, background
        self.dir = Path(store_dir)
        self.fp = FeatureParams.from_config(cfg.grasping, cfg.hand)
        self.models = self.dir / "models"
        rows = bind_store(self.dir, cfg, part, self.fp)
        self.rng = np.random.default_rng([cfg.seed, 21])
        self.log = RefitLog()
        self.context: dict[str, Any] = {}  # added to each row's extras (e.g. the bin and pick)
        self.last: dict[str, Any] | None = None  # the last row stored: seed, model_version, mode, S_mean
        self._current = ModelVersion(0)
        self._chosen: list[Chosen] = []
        self._lock = threading.RLock()
        self._future: Future[ModelVersion | str] | None = None
        self._again = False
        self._cfg_json = cfg.model_dump_json()
        names = (p.stem.rsplit("-v", 1)[1] for p in self.models.glob(f"{EXPERIMENT}-v*.skops"))
        saved = [int(k) for k in names if k.isdigit()]
        self._next = 1 + max(saved, default=0)
        self._asked = rows  # stored rows when the last refit was asked for
        if saved:  # resume: the latest version saved, as it was
            self._current = load_version(self.models / f"{EXPERIMENT}-v{max(saved)}.skops", self.fp,
                                         part.name)
            self._asked = self._current.rows
        elif rows >= cfg.learning.initial_trials and rows:  # rows but no version yet: fit them, here
            self._apply(refit_job(*self._job_args()))
        if background:
            _pool(cfg.learning.refit_nice)

    @classmethod
    def attach(cls, picker: Any, store_dir: str | Path, *, background: bool = True) -> OnlineLearner:
        """A learner on ``picker``'s grasp database and feasibility check, made its policy and its
        outcome listener (``picker.learner``): what ``binpick shift`` and ``serve --learn`` do."""
        old = picker.policy
        feasible = old.feasible
        use_penalty = old.scorer.use_penalty if isinstance(old, LearnedPolicy) else True
        learner = cls(picker.cfg, picker.part, store_dir, old.db, feasible, use_penalty=use_penalty,
                      background=background)
        picker.policy = learner
        picker.learner = learner
        return learner

    def _store(self, experiment: str | None = EXPERIMENT) -> TrialStore:
        """The store, through a connection of the calling thread (sqlite's rule)."""
        return TrialStore(self.dir, experiment=experiment)

    # ---------------------------------------------------------------------------- planning
    @property
    def current(self) -> ModelVersion:
        """The version planning rounds use now."""
        return self._current

    def mode(self, version: ModelVersion | None = None) -> Mode:
        """How a round plans with ``version`` (default the current one): "naive" without a forest,
        "explore" while it is not trusted (Thompson exploration), else "learned"."""
        v = self._current if version is None else version
        if v.model is None:
            return "naive"
        if not v.trusted and self.cfg.learning.exploration == "thompson":
            return "explore"
        return "learned"

    def plan(self, state: PlanningState) -> PlanResult:
        """One planning round (the Policy protocol) with the current version (read once)."""
        if self.db is None or self.feasible is None:
            raise DataError("this learner was opened to record outcomes only (no grasp database or robot)")
        v = self._current
        mode = self.mode(v)
        pause = self.cfg.learning.pause_refit and self.refitting
        with paused_refits() if pause else contextlib.nullcontext():
            if v.model is None:
                res = NaivePolicy(self.db, self.part, self.cfg, self.feasible).plan(state)
            else:
                model = v.model.sample(self.rng, self.cfg.learning.thompson_trees) if mode == "explore" \
                    else v.model
                policy = LearnedPolicy(self.db, self.part, self.cfg, self.feasible, model, self.use_penalty)
                res = policy.plan(state)
        if res.best is not None:
            self._chosen = [*self._chosen[-7:], Chosen(res.best, v, mode)]
        return res

    def __call__(self, state: PlanningState) -> ScoredGrasp | None:
        return self.plan(state).best

    @property
    def chosen(self) -> Chosen | None:
        """The grasp the latest planning round chose, with its version and mode (None: none yet,
        or its outcome was reported)."""
        return self._chosen[-1] if self._chosen else None

    # ---------------------------------------------------------------------------- outcomes
    def observe(self, grasp: ScoredGrasp | FloatArray, success: bool, valid: bool = True, *,
                feature: ArrayLike | None = None, version: int | None = None, reason: str = "",
                extras: dict[str, Any] | None = None) -> int | None:
        """The executed ``grasp``'s outcome: append its row to the store and start a refit when one
        is due; the row's seed, or None when nothing can be learned (its feature is unknown: a bare
        pose that none of this learner's recent rounds chose, and no ``feature`` given).

        grasp: the :class:`ScoredGrasp` executed, or its ``(4, 4)`` TCP pose (a caller that kept
        the plan on disk: ``feature`` and ``version`` then say what the plan said)."""
        T = grasp.candidate.T_world_tcp if isinstance(grasp, ScoredGrasp) else np.asarray(grasp, np.float64)
        ch = next((c for c in reversed(self._chosen)
                   if np.allclose(c.grasp.candidate.T_world_tcp, T, atol=MATCH_M)), None)
        self._chosen = []
        g = grasp if isinstance(grasp, ScoredGrasp) else (ch.grasp if ch is not None else None)
        f = feature if feature is not None else (None if g is None else g.feature)
        if f is None:
            return None
        f = np.asarray(f, dtype=np.float64).reshape(-1)
        if f.size != self.fp.size:
            raise DataError(f"a feature of {f.size} values, the config's has {self.fp.size}")
        v = ch.version if ch is not None else None
        if v is None and version is not None and int(version) == self._current.version:
            v = self._current  # a plan kept on disk, made with the version still in use
        mode: str = ch.mode if ch is not None else "unknown"
        s_mean = None
        if v is not None and v.model is not None:
            s_mean = float(v.model.success_probability(f[None])[0])
        rec = TrialRecord(
            0, self.part.name, bool(success), bool(valid), tuple(float(x) for x in f),
            None if g is None else int(g.n_b), None if g is None else float(g.stability), s_mean,
            config_hash=config_hash(self.cfg), reason=reason,
            extras={"model_version": v.version if v is not None else -1 if version is None else int(version),
                    "mode": mode, "S_used": None if g is None or np.isnan(g.S) else round(float(g.S), 5),
                    **self.context, **(extras or {})})
        with self._store() as st:
            seed = st.append(rec)
            rows = len(st)
        self.last = {"seed": seed, "model_version": rec.extras["model_version"], "mode": mode,
                     "S_mean": s_mean}
        if self._due(rows):
            self._asked = rows
            self.refit()
        return seed

    def _due(self, rows: int) -> bool:
        lc = self.cfg.learning
        if rows < max(lc.initial_trials, 1):
            return False
        if self._current.model is None:
            return True  # cold start: try at every pick until a fit has both outcomes
        return rows - self._asked >= lc.refit_every

    # ------------------------------------------------------------------------------ refits
    def refit(self) -> None:
        """Refit now: in the background process (one at a time; asked while one runs, it runs once
        more after it) or, with ``background=False``, here."""
        if not self.background:
            self._apply(refit_job(*self._job_args()))
            return
        with self._lock:
            if self._future is not None and not self._future.done():
                self._again = True
                return
            self._submit()

    def _submit(self) -> None:
        """Hand the next refit to the worker process (called holding the lock)."""
        pool = _pool(self.cfg.learning.refit_nice)
        self._future = pool.submit(refit_job, *self._job_args())
        self._future.add_done_callback(self._done)

    def _job_args(self) -> tuple[str, str, str, int, str]:
        """The arguments of :func:`refit_job` for the next version of this learner."""
        return str(self.dir), self._cfg_json, self.part.name, self._next, self.part.fingerprint

    def _done(self, fut: Future[ModelVersion | str]) -> None:
        try:
            res: ModelVersion | str = fut.result()
        except Exception as exc:  # the worker died, or the fit raised: the old model stays
            res = f"{type(exc).__name__}: {exc}"
        self._apply(res)
        with self._lock:
            if self._again:
                self._again = False
                self._submit()

    def _apply(self, res: ModelVersion | str) -> None:
        """Swap a fitted version in (one assignment), or count a refit that kept the old model."""
        with self._lock:
            if isinstance(res, str):
                self.log.failed += 1
                self.log.last_error = f"{res}: kept version {self._current.version}"
                return
            self._next = res.version + 1
            self._current = res  # the swap: rounds from now on plan with it
            self.log.versions.append(res.as_dict())

    def training_rows(self) -> tuple[FloatArray, np.ndarray, int]:
        """See :func:`training_rows` (this learner's store, part and feature)."""
        return training_rows(self.dir, self.part.name, self.fp, self.part.fingerprint)

    def wait(self) -> None:
        """Return once no refit runs or is queued (tests; the end of a shift)."""
        while True:
            with self._lock:
                fut = self._future
            if fut is None or (fut.done() and not self._again):
                return
            try:
                fut.result()
            except Exception:  # counted by _done
                pass
            time.sleep(0.01)  # let _done run (and submit the queued one)

    @property
    def refitting(self) -> bool:
        fut = self._future
        return fut is not None and not fut.done()

    def close(self) -> None:
        """Wait for a running or queued refit of this learner (the worker process stays, shared)."""
        self.wait()

    def __enter__(self) -> OnlineLearner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def summary(self) -> dict[str, Any]:
        """The learner as a report shows it."""
        v = self._current
        return {"model_version": v.version, "mode": self.mode(v), "trusted": v.trusted,
                "refits": len(self.log.versions), "refits_failed": self.log.failed,
                "last_refit_error": self.log.last_error, "versions": list(self.log.versions)}


def calibration(S: ArrayLike, y: ArrayLike, bins: int = 10) -> dict[str, Any]:
    """Brier score of the predictions ``S (n,)`` against the outcomes ``y (n,)`` and their
    reliability curve: per bin of ``S`` (``bins`` equal widths over [0, 1]) the mean prediction,
    the observed success rate and the count (empty bins left out)."""
    S = np.asarray(S, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if len(S) == 0:
        return {"brier": None, "n": 0, "curve": []}
    k = np.clip((S * bins).astype(int), 0, bins - 1)
    curve = [{"predicted": round(float(S[k == b].mean()), 4), "observed": round(float(y[k == b].mean()), 4),
              "n": int((k == b).sum())} for b in range(bins) if (k == b).any()]
    return {"brier": round(float(np.mean((S - y) ** 2)), 4), "n": len(S), "curve": curve}
