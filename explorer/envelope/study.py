"""The operating envelope from a pool of perceived test samples: adaptive, anytime-valid.

(The images may also be rendered on demand instead: ``explorer.envelope.render``, a source
with the same three methods as :class:`PoolSource`.)

For a frozen abstraction (its file's sha256 recorded) and a pool (the ``--split`` rows of a
samples folder), every (cell, environment) pair gets the pool's rows of that cell and
environment in a seeded order (without replacement). Rounds of ``batch`` draws go where the
next image is worth most: pairs still undecided, the ones nearest to a decision first (the
images they would still need at their current share, :func:`_need`); a cell without a
certified ball draws nothing ("no ball": precision 0 by construction). A pair stops when
the map's rule (``explorer.envelope.sequential.rejections``) rejects one of its two
hypotheses, or at its budget, or when its rows run out.

The state (images drawn per pair, the round) is written atomically to ``DIR/state.json``
after every round, so a killed run resumes where it stood and ends with the same decisions;
a state of other settings or inputs is refused. Which pairs have stopped needs no record:
a decided pair draws no more, so its e-values are frozen, and under all three rules a
hypothesis rejected once stays rejected (the others' e-values may fall, but the frozen ones
keep the rejected count's thresholds met), so the decided pairs are those the rule rejects
now.
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.model import Abstraction
from explorer.abstraction.precision import pair_outcomes, select_rows
from explorer.envelope.sequential import (
    Rule,
    budget_note,
    check_level,
    check_rule,
    confidence_sequence,
    e_value,
    fewest_images_precise,
    guarantee,
    log_e_imprecise,
    log_e_precise,
    next_threshold,
    rejections,
    wilson_decisions,
)
from explorer.envelope.worst import worst_by_cell
from explorer.errors import ExplorerError
from explorer.samples import atomic_write_bytes, read_json_object, read_samples, write_json

SCHEMA = "explorer.envelope/1"
STATE_SCHEMA = "explorer.envelope-state/1"
STATE_FILE = "state.json"
JSON_FILE = "envelope.json"
CSV_FILE = "envelope.csv"
DECISIONS = ("precise", "imprecise", "undecided", "no ball")
CSV_COLUMNS = ("cell", "environment", "decision", "images", "inside", "lower", "upper",
               "e_precise", "e_imprecise", "pool_images", "pool_inside", "fixed_decision",
               "worst")


@dataclass(frozen=True)
class EnvelopeConfig:
    """The settings of one envelope; a resumed run must have the same."""

    tau: float = 0.9
    alpha: float = 0.05
    budget: int = 300
    rule: Rule = "ebh"
    seed: int = 0
    batch: int = 100
    split: str = "test"

    def checked(self) -> EnvelopeConfig:
        if isinstance(self.budget, bool) or int(self.budget) != self.budget or self.budget < 1:
            raise ExplorerError(f"bad budget {self.budget!r}: at least 1 image per pair")
        if isinstance(self.batch, bool) or int(self.batch) != self.batch or self.batch < 1:
            raise ExplorerError(f"bad batch {self.batch!r}: at least 1 image per round")
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ExplorerError(f"bad seed {self.seed!r}: a whole number >= 0")
        return EnvelopeConfig(check_level("tau", self.tau), check_level("alpha", self.alpha),
                              int(self.budget), check_rule(self.rule), int(self.seed),
                              int(self.batch), str(self.split))


@dataclass
class Pairs:
    """The (cell, environment) pairs and each one's outcomes in its seeded draw order."""

    cells: list[str]          # "i,j"
    envs: list[str]
    ball: np.ndarray          # (P,) bool: the cell has a certified ball
    outcomes: list[np.ndarray] = field(repr=False)  # per pair: inside the ball, draw order
    cumulative: list[np.ndarray] = field(repr=False)  # per pair: inside among the first n

    def __len__(self) -> int:
        return len(self.cells)

    def caps(self, budget: int) -> np.ndarray:
        return np.array([min(budget, len(o)) for o in self.outcomes], np.int64)

    def inside(self, n: np.ndarray) -> np.ndarray:
        return np.array([c[k] for c, k in zip(self.cumulative, n)], np.int64)


@dataclass
class EnvelopeResult:
    """What :func:`run_envelope` left: ``complete`` False when ``max_batches`` stopped it."""

    complete: bool
    folder: Path
    document: dict[str, Any] | None
    rounds: int


def file_hash(path: str | os.PathLike) -> str:
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return f"sha256:{digest}"


def _pair_rng(seed: int, cell: str, env: str) -> np.random.Generator:
    """The draw order's generator of one pair: keyed by its content, not its position."""
    key = int.from_bytes(hashlib.sha256(f"{cell}|{env}".encode()).digest()[:8], "little")
    return np.random.default_rng(np.random.SeedSequence([seed, key]))


def check_same_system(document: dict[str, Any], manifest: dict[str, Any]) -> None:
    """The pool must be of the abstraction's system, with the same definition hash."""
    def record(doc: dict[str, Any]) -> tuple[Any, Any]:
        rec = doc.get("system_record") or {}
        name = doc.get("system")
        return (rec.get("name") or (name.get("name") if isinstance(name, dict) else name),
                rec.get("hash"))

    (a_name, a_hash), (p_name, p_hash) = record(document), record(manifest)
    if a_name and p_name and str(a_name).lower() != str(p_name).lower():
        raise ExplorerError(f"the pool is of system {p_name!r}, the abstraction of {a_name!r}")
    if a_hash and p_hash and a_hash != p_hash:
        raise ExplorerError(f"the pool's system definition (hash {str(p_hash)[:16]}) differs "
                            f"from the abstraction's ({str(a_hash)[:16]})")


def build_pairs(abstraction: Abstraction, pool: Any, seed: int | None,
                envs: list[str] | None = None) -> Pairs:
    """Every (cell, environment) pair of the abstraction's cells and the environment labels
    (default: the pool's); each pair's rows in a seeded order (``seed`` None: the table's)."""
    where, inside, counted = pair_outcomes(abstraction, pool.states(), pool.ground_truth(),
                                           pool.percepts(), pool.flag)
    envs = sorted(set(pool.env.tolist())) if envs is None else envs
    cells, labels, ball, outcomes = [], [], [], []
    for k, cell in enumerate(abstraction.cells):
        key = ",".join(str(i) for i in cell.index)
        for env in envs:
            rows = np.flatnonzero((where == k) & counted & (pool.env == env))
            order = rows if seed is None else rows[_pair_rng(seed, key, env).permutation(rows.size)]
            cells.append(key)
            labels.append(env)
            ball.append(cell.has_ball)
            outcomes.append(inside[order])
    cumulative = [np.concatenate([[0], np.cumsum(o, dtype=np.int64)]) for o in outcomes]
    return Pairs(cells, labels, np.array(ball, bool), outcomes, cumulative)


def _need(n: np.ndarray, s: np.ndarray, log_e: np.ndarray, threshold: float,
          tau: float) -> np.ndarray:
    """Images a pair would still need at its current share: the e-value it lacks over the
    information per image (the Kullback-Leibler divergence of the smoothed share from tau)."""
    share = (s + 0.5) / (n + 1.0)
    kl = share * np.log(share / tau) + (1 - share) * np.log((1 - share) / (1 - tau))
    return np.maximum(threshold - log_e, 0.0) / np.maximum(kl, 1e-9)


class _State:
    """Images drawn per pair and the round; in ``DIR/state.json``."""

    def __init__(self, folder: Path, settings: dict[str, Any], size: int) -> None:
        self.path = folder / STATE_FILE
        self.settings = settings
        self.images = np.zeros(size, np.int64)
        self.rounds = 0
        if self.path.is_file():
            self._load(size)

    def _load(self, size: int) -> None:
        saved = read_json_object(self.path)
        if saved.get("schema") != STATE_SCHEMA or saved.get("settings") != self.settings:
            raise ExplorerError(f"{self.path} is a run of other settings or inputs; give "
                                "another --out folder, or delete it to start again")
        images = saved.get("images")
        if not (isinstance(images, list) and len(images) == size):
            raise ExplorerError(f"{self.path} is corrupt: delete it to start again")
        self.images = np.array(images, np.int64)
        self.rounds = int(saved.get("rounds", 0))

    def save(self) -> None:
        write_json(self.path, {"schema": STATE_SCHEMA, "settings": self.settings,
                               "rounds": self.rounds, "images": self.images.tolist()})


def _log_evidence(pairs: Pairs, n: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray,
                                                                       np.ndarray]:
    s = pairs.inside(n)
    return s, log_e_precise(s, n, tau), log_e_imprecise(s, n, tau)


def _rejected(log_a: np.ndarray, log_b: np.ndarray, ball: np.ndarray, config: EnvelopeConfig
              ) -> tuple[np.ndarray, np.ndarray]:
    """The rule over both hypotheses of every pair with a ball: (precise, imprecise)."""
    both = rejections(np.concatenate([log_a[ball], log_b[ball]]), config.alpha, config.rule)
    precise, imprecise = np.zeros(ball.size, bool), np.zeros(ball.size, bool)
    precise[ball], imprecise[ball] = both[:ball.sum()], both[ball.sum():]
    return precise, imprecise


class PoolSource:
    """The pairs' images from the ``split`` rows of an existing perceived samples folder,
    each pair's in a seeded order (``--pool``)."""

    fixed_design = True  # the whole pool is the fixed design to compare with

    def __init__(self, path: str | os.PathLike, split: str = "test") -> None:
        self.path, self.split = Path(path), split

    def open(self, abstraction: Abstraction, seed: int, folder: Path) -> tuple[Pairs, dict]:
        """The pairs and the pool's record (path, content hash, split)."""
        samples, manifest = read_samples(self.path)
        check_same_system(abstraction.data, manifest)
        pool = select_rows(samples, self.split, None)
        if len(pool) == 0:
            raise ExplorerError(f"the pool {self.path} holds no rows of split {self.split}")
        record = {"path": str(self.path.resolve()), "hash": manifest.get("content_hash"),
                  "split": self.split}
        return build_pairs(abstraction, pool, seed), record

    def caps(self, pairs: Pairs, budget: int) -> np.ndarray:
        return pairs.caps(budget)

    def grow(self, pairs: Pairs, images: np.ndarray) -> Pairs:
        return pairs  # every row is there already


def run_envelope(abstraction_path: str | os.PathLike, pool: str | os.PathLike | Any,
                 out: str | os.PathLike, config: EnvelopeConfig = EnvelopeConfig(), *,
                 max_batches: int | None = None, progress: bool = True) -> EnvelopeResult:
    """Decide every (cell, environment) pair; write ``out/envelope.json`` and
    ``out/envelope.csv`` once every pair has stopped.

    ``pool``: a samples folder (its ``config.split`` rows, :class:`PoolSource`) or a source
    of images with the same methods (``explorer.envelope.render.RenderSource``).
    ``max_batches``: stop after that many rounds of this call (the state is kept; call
    again to go on)."""
    from tqdm.auto import tqdm

    config = config.checked()
    abstraction = Abstraction.read(abstraction_path)
    if not any(cell.has_ball for cell in abstraction.cells):
        raise ExplorerError(f"{abstraction_path} has no cell with a certified ball: there is "
                            "no precision to decide")
    source = pool if hasattr(pool, "grow") else PoolSource(pool, config.split)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    pairs, record = source.open(abstraction, config.seed, folder)
    sources = {"abstraction": {"path": str(Path(abstraction_path).resolve()),
                               "hash": file_hash(abstraction_path)},
               "pool": record}
    state = _State(folder, {**asdict(config), "abstraction_hash": sources["abstraction"]["hash"],
                            "pool_hash": record["hash"]}, len(pairs))
    caps = source.caps(pairs, config.budget)
    pairs = source.grow(pairs, state.images)  # a killed round's images, if any were lost
    hypotheses = 2 * int(pairs.ball.sum())
    note = budget_note(config.budget, config.tau, config.alpha, config.rule, hypotheses)
    if note is not None and progress:
        print(note, file=sys.stderr)
    bar = tqdm(total=int(caps[pairs.ball].sum()), initial=int(state.images.sum()),
               desc="envelope", unit="image", file=sys.stderr, disable=None if progress else True,
               leave=False)
    done_here = 0
    try:
        while True:
            s, log_a, log_b = _log_evidence(pairs, state.images, config.tau)
            precise, imprecise = _rejected(log_a, log_b, pairs.ball, config)
            active = pairs.ball & ~(precise | imprecise) & (state.images < caps)
            if not active.any():
                break
            if max_batches is not None and done_here >= max_batches:
                state.save()
                return EnvelopeResult(False, folder, None, state.rounds)
            threshold = next_threshold(hypotheses, int((precise | imprecise).sum()),
                                       config.alpha, config.rule)
            need = _need(state.images, s, np.maximum(log_a, log_b), threshold, config.tau)
            chosen = np.flatnonzero(active)
            chosen = chosen[np.lexsort((chosen, need[chosen]))][:config.batch]
            step = max(1, config.batch // chosen.size)
            before = int(state.images.sum())
            images = state.images.copy()
            images[chosen] = np.minimum(images[chosen] + step, caps[chosen])
            pairs = source.grow(pairs, images)  # kept before the state that counts them
            state.images = images
            state.rounds += 1
            done_here += 1
            state.save()
            bar.update(int(state.images.sum()) - before)
    finally:
        bar.close()
    state.save()
    document = envelope_document(pairs, state.images, config, sources, state.rounds,
                                 fixed_design=source.fixed_design)
    write_json(folder / JSON_FILE, document)
    atomic_write_bytes(folder / CSV_FILE, envelope_csv(document["pairs"]).encode("utf-8"))
    return EnvelopeResult(True, folder, document, state.rounds)


def envelope_document(pairs: Pairs, images: np.ndarray, config: EnvelopeConfig,
                      sources: dict[str, Any], rounds: int, *,
                      fixed_design: bool = True) -> dict[str, Any]:
    """envelope.json: the settings, inputs, guarantee, totals, one row per pair and the
    worst environment per cell (``explorer.envelope.worst``).

    ``fixed_design``: the pool is a fixed design to compare with (its columns and the
    comparison are null otherwise: images rendered for the envelope are not one)."""
    s, log_a, log_b = _log_evidence(pairs, images, config.tau)
    precise, imprecise = _rejected(log_a, log_b, pairs.ball, config)
    lower, upper = confidence_sequence(s, images, config.alpha)
    pool_n = np.array([len(o) for o in pairs.outcomes], np.int64)
    pool_s = np.array([c[-1] for c in pairs.cumulative], np.int64)
    fixed_p, fixed_i = wilson_decisions(pool_s, pool_n, config.tau, config.alpha)
    rows = []
    for k in range(len(pairs)):
        ball = bool(pairs.ball[k])
        decision = ("no ball" if not ball else "precise" if precise[k] else
                    "imprecise" if imprecise[k] else "undecided")
        fixed = (None if not fixed_design else "no ball" if not ball else
                 "precise" if fixed_p[k] else "imprecise" if fixed_i[k] else "undecided")
        rows.append({
            "cell": pairs.cells[k], "environment": pairs.envs[k], "decision": decision,
            "images": int(images[k]), "inside": int(s[k]),
            "lower": round(float(lower[k]), 6) if ball else None,
            "upper": round(float(upper[k]), 6) if ball else None,
            "e_precise": float(f"{e_value(log_a[k]):.6g}") if ball else None,
            "e_imprecise": float(f"{e_value(log_b[k]):.6g}") if ball else None,
            "pool_images": int(pool_n[k]) if fixed_design else None,
            "pool_inside": int(pool_s[k]) if fixed_design else None,
            "fixed_decision": fixed,
        })
    cells = worst_by_cell(rows)
    worst = {(c["cell"], c["environment"]) for c in cells}
    for row in rows:  # the csv's column: the row of its cell's worst environment
        row["worst"] = (row["cell"], row["environment"]) in worst
    hypotheses = 2 * int(pairs.ball.sum())
    totals = {d: sum(1 for r in rows if r["decision"] == d) for d in DECISIONS}
    fixed_totals = {d: sum(1 for r in rows if r["fixed_decision"] == d) for d in DECISIONS}
    return {
        "schema": SCHEMA,
        "settings": asdict(config),
        **sources,
        "environments": sorted(set(pairs.envs)),
        "hypotheses": hypotheses,
        "guarantee": guarantee(config.rule, config.tau, config.alpha, hypotheses),
        # the images, all inside the ball, a precise decision takes at the least
        "fewest_images_precise": fewest_images_precise(config.tau, config.alpha, config.rule,
                                                       hypotheses),
        "interval": (f"lower, upper: the pair's own Beta(1, 1)-mixture confidence sequence at "
                     f"{100 * (1 - config.alpha):g} % (time-uniform; not adjusted for the "
                     "map's many pairs)"),
        "fixed_design": (f"all of the pool's images per pair, a two-sided Wilson interval at "
                         f"{100 * (1 - config.alpha):g} % computed once") if fixed_design
        else None,
        "rounds": rounds,
        "totals": {**totals, "pairs": len(rows), "images": int(images.sum()),
                   "pool_images": int(pool_n[pairs.ball].sum()) if fixed_design else None},
        "fixed_totals": fixed_totals if fixed_design else None,
        "comparison": compare_with_fixed(rows) if fixed_design else None,
        "pairs": rows,
        "cells": cells,
    }


def compare_with_fixed(rows: list[dict[str, Any]]) -> dict[str, int]:
    """The adaptive decisions against the fixed design's, over the pairs with a ball; the
    images of each (the fixed design's: every pool image, cells without a ball included)."""
    def decided(value: str) -> bool:
        return value in ("precise", "imprecise")

    ball = [r for r in rows if r["decision"] != "no ball"]
    return {
        "fixed_decided": sum(decided(r["fixed_decision"]) for r in ball),
        "adaptive_decided": sum(decided(r["decision"]) for r in ball),
        "both_decided": sum(decided(r["decision"]) and decided(r["fixed_decision"])
                            for r in ball),
        "agree": sum(decided(r["decision"]) and r["decision"] == r["fixed_decision"]
                     for r in ball),
        "contradict": sum(decided(r["decision"]) and decided(r["fixed_decision"])
                          and r["decision"] != r["fixed_decision"] for r in ball),
        "images": sum(r["images"] for r in ball),
        "fixed_images": sum(r["pool_images"] for r in rows),
    }


def envelope_csv(rows: list[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if row[k] is None else row[k] for k in CSV_COLUMNS})
    return buffer.getvalue()


def read_envelope(folder: str | os.PathLike) -> dict[str, Any]:
    """The envelope.json of a finished envelope folder."""
    path = Path(folder) / JSON_FILE
    if not path.is_file():
        raise ExplorerError(f"no {JSON_FILE} in {folder}: run `explorer envelope` to finish it")
    document = read_json_object(path)
    if document.get("schema") != SCHEMA:
        raise ExplorerError(f"{path}: schema {document.get('schema')!r}, expected {SCHEMA!r}")
    return document
