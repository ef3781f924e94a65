"""The trial store ``RUN/trials.sqlite``: one row per pick trial, committed as it finishes.

A crash loses nothing already committed, and a rerun resumes: :meth:`TrialStore.pending`
returns the seeds not yet stored. One file can hold several experiments side by side
(``TrialStore(run, experiment="train/rect")``, what ``binpick reproduce`` does): each gets its
own table of the same columns and its own part, config hash and feature parameters in ``meta``.
The store remembers the part, the feature parameters and a
hash of the config it was collected with (table ``meta``); reopening it for another part or
another config raises :class:`~binpick.errors.DataError` rather than mixing two experiments.

Columns of ``trials``: seed (primary key), part, success, valid, feature (JSON list of
``b_y*b_z`` counts, NULL when no grasp was planned), n_b, stability, predicted_s (NULL for the
naive policy), touched (JSON list of other parts the fingers touched), other_lifted, timings
(JSON ``{stage: seconds}``), config_hash, reason, extras (JSON), created (UTC ISO time).
"""

from __future__ import annotations

import json
import math
import re
import sqlite3
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from binpick.errors import DataError

STORE_NAME = "trials.sqlite"
STORE_FORMAT = 1

_META = "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);"
_TRIALS = """
CREATE TABLE IF NOT EXISTS {table} (
    seed INTEGER PRIMARY KEY,
    part TEXT NOT NULL,
    success INTEGER NOT NULL,
    valid INTEGER NOT NULL,
    feature TEXT,
    n_b INTEGER,
    stability REAL,
    predicted_s REAL,
    touched TEXT NOT NULL,
    other_lifted INTEGER NOT NULL,
    timings TEXT NOT NULL,
    config_hash TEXT NOT NULL,
    reason TEXT NOT NULL,
    extras TEXT NOT NULL,
    created TEXT NOT NULL
);
"""


@dataclass(frozen=True)
class TrialRecord:
    """One trial. feature: ``(b_y*b_z,)`` counts of the executed grasp, or None (no grasp)."""

    seed: int
    part: str
    success: bool
    valid: bool = True
    feature: tuple[float, ...] | None = None
    n_b: int | None = None
    stability: float | None = None
    predicted_s: float | None = None
    touched: tuple[int, ...] = ()
    other_lifted: bool = False
    timings: dict[str, float] = field(default_factory=dict)
    config_hash: str = ""
    reason: str = ""
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def finger_contact(self) -> bool:
        """True when a finger touched another part."""
        return len(self.touched) > 0


def _opt_float(v: float | None) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def _row(rec: TrialRecord) -> tuple[Any, ...]:
    """The ``trials`` columns of ``rec``, in order."""
    feature = None if rec.feature is None else json.dumps([float(x) for x in rec.feature])
    return (
        int(rec.seed),
        rec.part,
        int(bool(rec.success)),
        int(bool(rec.valid)),
        feature,
        None if rec.n_b is None else int(rec.n_b),
        _opt_float(rec.stability),
        _opt_float(rec.predicted_s),
        json.dumps([int(i) for i in rec.touched]),
        int(bool(rec.other_lifted)),
        json.dumps({k: float(v) for k, v in rec.timings.items()}, sort_keys=True),
        rec.config_hash,
        rec.reason,
        json.dumps(rec.extras, sort_keys=True, default=float),
        datetime.now(UTC).isoformat(timespec="seconds"),
    )


class TrialStore:
    """``RUN/trials.sqlite``. Use as a context manager or call :meth:`close`."""

    def __init__(self, run_dir: str | Path, create: bool = True, experiment: str | None = None):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / STORE_NAME
        self.experiment = experiment
        if experiment is not None and not re.fullmatch(r"[A-Za-z0-9_./-]{1,80}", experiment):
            raise DataError(f"experiment name {experiment!r}: use letters, digits and _ . / -")
        # the default experiment is collect's table "trials"; others get "trials__<name>"
        self.table = "trials" if experiment is None else "trials__" + re.sub(r"[^A-Za-z0-9_]", "_",
                                                                                   experiment)
        self._prefix = "" if experiment is None else experiment + ":"
        if not self.path.is_file():
            if not create:
                raise DataError(
                    f"no trial store in {self.run_dir} (expected {self.path}); run 'binpick collect' first"
                )
            self.run_dir.mkdir(parents=True, exist_ok=True)
        try:
            self.conn = sqlite3.connect(self.path)
            self.conn.executescript(_META + _TRIALS.format(table=self.table))
            fmt = self.get_meta("format")
            if fmt is None:
                self.set_meta("format", str(STORE_FORMAT))
            elif fmt != str(STORE_FORMAT):
                raise DataError(f"{self.path}: trial store format {fmt}, expected {STORE_FORMAT}")
        except sqlite3.DatabaseError as exc:
            raise DataError(f"{self.path} is not a binpick trial store: {exc}") from None

    # -- meta ---------------------------------------------------------------------------------
    def get_meta(self, key: str) -> str | None:
        row = self.conn.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else str(row[0])

    def set_meta(self, key: str, value: str) -> None:
        with self.conn:
            self.conn.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (key, value))

    def bind(self, part: str, cfg_hash: str, feature_params: dict[str, Any] | None = None,
             mesh: str | None = None) -> None:
        """Record (first time) or check (later) the experiment this store belongs to: the part's
        name, the config hash, the feature parameters and ``mesh``, the part's geometry
        (:attr:`binpick.parts.Part.fingerprint`: two meshes of one file name are two parts)."""
        want = {"part": part, "config_hash": cfg_hash}
        if feature_params is not None:
            want["feature_params"] = json.dumps(feature_params, sort_keys=True)
        if mesh is not None:
            want["mesh"] = mesh
        for k, v in want.items():
            have = self.get_meta(self._prefix + k)
            if have is None:
                self.set_meta(self._prefix + k, v)
            elif have != v and k == "mesh":
                raise DataError(
                    f"{self.path} holds trials of another part named {part!r} (mesh {have}, this one "
                    f"{v}): the geometry changed; use another folder for this mesh"
                )
            elif have != v:
                raise DataError(
                    f"{self.path} holds trials with {k} = {have}, not {v}: use another run "
                    "folder (or the same config and part to resume)"
                )

    @property
    def feature_params(self) -> dict[str, Any] | None:
        v = self.get_meta(self._prefix + "feature_params")
        return None if v is None else json.loads(v)

    # -- trials -------------------------------------------------------------------------------
    def add(self, rec: TrialRecord) -> None:
        """Insert and commit one trial (a seed already stored raises DataError)."""
        try:
            with self.conn:
                self.conn.execute(f"INSERT INTO {self.table} VALUES ({', '.join('?' * 15)})", _row(rec))
        except sqlite3.IntegrityError:
            raise DataError(f"trial with seed {rec.seed} is already in {self.path}") from None

    def append(self, rec: TrialRecord) -> int:
        """Insert and commit ``rec`` under the next free seed (one past the largest stored, in the
        same statement: two writers of one file never take the same), ignoring ``rec.seed``; the
        seed it was stored under. The online learner's rows are numbered so."""
        with self.conn:
            cur = self.conn.execute(
                f"INSERT INTO {self.table} SELECT COALESCE(MAX(seed), 0) + 1, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, "
                f"?, ?, ?, ? FROM {self.table}", _row(rec)[1:])
        return int(cur.lastrowid or 0)

    def remove(self, seeds: Iterable[int]) -> int:
        """Delete the trials of ``seeds`` (a resumed run drops the rows of a bin it replays); how
        many were stored."""
        ids = [(int(s),) for s in seeds]
        with self.conn:
            before = len(self)
            self.conn.executemany(f"DELETE FROM {self.table} WHERE seed = ?", ids)
            return before - len(self)

    def seeds(self) -> set[int]:
        return {int(r[0]) for r in self.conn.execute(f"SELECT seed FROM {self.table}")}

    def pending(self, seeds: Iterable[int]) -> list[int]:
        """The seeds (in the given order) that are not stored yet: what a resumed run still runs."""
        done = self.seeds()
        return [int(s) for s in seeds if int(s) not in done]

    def __len__(self) -> int:
        return int(self.conn.execute(f"SELECT COUNT(*) FROM {self.table}").fetchone()[0])

    def records(self, valid_only: bool = False) -> list[TrialRecord]:
        q = f"SELECT * FROM {self.table}" + (" WHERE valid = 1" if valid_only else "") + " ORDER BY seed"
        out = []
        for r in self.conn.execute(q):
            (
                seed,
                part,
                success,
                valid,
                feature,
                n_b,
                stab,
                s,
                touched,
                other,
                timings,
                ch,
                reason,
                extras,
                _created,
            ) = r
            out.append(
                TrialRecord(
                    int(seed),
                    part,
                    bool(success),
                    bool(valid),
                    None if feature is None else tuple(json.loads(feature)),
                    n_b,
                    stab,
                    s,
                    tuple(json.loads(touched)),
                    bool(other),
                    json.loads(timings),
                    ch,
                    reason,
                    json.loads(extras),
                )
            )
        return out

    def training_data(self) -> tuple[np.ndarray, np.ndarray]:
        """``X (n, b_y*b_z)`` features and ``y (n,)`` outcomes of the valid trials with a grasp."""
        recs = [r for r in self.records(valid_only=True) if r.feature is not None]
        if not recs:
            return np.zeros((0, 0)), np.zeros(0, dtype=np.int64)
        X = np.asarray([r.feature for r in recs], dtype=np.float64)
        y = np.asarray([int(r.success) for r in recs], dtype=np.int64)
        return X, y

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> TrialStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def load_training_data(run_dirs: Iterable[str | Path]) -> tuple[np.ndarray, np.ndarray, str, dict[str, Any]]:
    """Features, outcomes, part and feature parameters pooled from several run folders.

    Raises DataError for a missing or empty run and for runs of different parts or features.
    """
    Xs, ys = [], []
    part: str | None = None
    mesh: str | None = None
    fparams: dict[str, Any] | None = None
    dirs = [Path(d) for d in run_dirs]
    if not dirs:
        raise DataError("no run folder given")
    for d in dirs:
        if not d.is_dir():
            raise DataError(f"run folder not found: {d}")
        with TrialStore(d, create=False) as st:
            X, y = st.training_data()
            p, fp, m = st.get_meta("part"), st.feature_params, st.get_meta("mesh")
        if len(y) == 0:
            raise DataError(f"{d} has no valid trials with a grasp to train on")
        if part is not None and p != part:
            raise DataError(
                f"{d} holds trials of part {p!r}, the others of {part!r}: train one part at a time"
            )
        if mesh is not None and m is not None and m != mesh:
            raise DataError(f"{d} holds trials of another mesh named {p!r} (mesh {m}, the others {mesh}): "
                            "train one part at a time")
        if fparams is not None and fp != fparams:
            raise DataError(f"{d} was collected with other feature parameters than the other runs")
        part, fparams, mesh = p, fp, mesh or m
        Xs.append(X)
        ys.append(y)
    widths = {X.shape[1] for X in Xs}
    if len(widths) != 1:
        raise DataError(f"runs have features of different sizes {sorted(widths)}")
    return np.concatenate(Xs), np.concatenate(ys), part or "", fparams or {}


def record_from(
    seed: int,
    part: str,
    grasp: Any,
    outcome: Any,
    timings: dict[str, float] | None = None,
    cfg_hash: str = "",
    extras: dict[str, Any] | None = None,
) -> TrialRecord:
    """A :class:`TrialRecord` from a planned grasp (a ``ScoredGrasp`` or None) and a ``PickOutcome``.

    With ``grasp=None`` (nothing feasible) pass ``outcome=None``: the trial is stored as invalid
    with reason "no grasp".
    """
    if grasp is None:
        return TrialRecord(
            int(seed),
            part,
            False,
            False,
            reason="no grasp",
            timings=dict(timings or {}),
            config_hash=cfg_hash,
            extras=dict(extras or {}),
        )
    S = float(grasp.S)
    return TrialRecord(
        int(seed),
        part,
        bool(outcome.success),
        bool(outcome.valid),
        tuple(float(x) for x in np.asarray(grasp.feature).ravel()),
        int(grasp.n_b),
        float(grasp.stability),
        None if math.isnan(S) else S,
        tuple(int(i) for i in outcome.touched),
        bool(outcome.other_lifted),
        dict(timings or {}),
        cfg_hash,
        outcome.reason,
        dict(extras or {}),
    )
