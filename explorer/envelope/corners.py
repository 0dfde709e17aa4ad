"""Corner cases: per (cell, environment), the percept furthest outside its safe ball.

A seeded CMA-ES search (the ``cma`` package) moves over the state inside the cell (y,
theta), the position x along the row or road (the system's ``x_range``) and, where the
scene jitters its lighting per sample, the jitter's three draws u in [-1, 1]
(``Scene.jitter_draws``): the same box the test images are drawn from uniformly. Its
objective is the percept's distance from the cell's centre A z* + b in the abstraction's
norm over the radius (> 1: outside the ball); a failed perception (flag != 0) or a percept
outside the percept domain Z is outside whatever its distance, as for precision. Each pair
has a budget of renders; the same budget of uniform draws (image k from
``explorer.envelope.render.pair_image``, as ``explorer envelope`` renders them) is the
comparison: renders to the first failure and the worst margin, for both.

In a sublevel form (V1's Inv_c, or a certificate's Inv) a ball holds only for states of
Inv, so both methods render states of Inv only: the search gives a point outside Inv the
lowest fitness without rendering it (at most ``MAX_PROPOSALS`` points per render of the
budget are proposed), the uniform draws replace such a state by the next redraw's, as
``explorer envelope`` does.

The witness of a pair is its worst percept: state, environment, seed or jitter draws,
percept, objective and image (PNG), in ``DIR/corners.json`` and ``DIR/images``; each can be
rendered again from its record (``explorer.scene.render_sample``). Witnesses are not
uniform samples, so no precision estimate or envelope counts them.
"""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from explorer.abstraction.model import Abstraction, CellRecord, norm_of, radius_to_json
from explorer.envelope.render import pair_image
from explorer.envelope.study import file_hash
from explorer.errors import ExplorerError
from explorer.samples import atomic_write_bytes, write_json

SCHEMA = "explorer.corners/1"
JSON_FILE = "corners.json"
IMAGES = "images"
STATE_AXES = ("y", "theta", "x")
JITTER_AXES = ("jitter_diffuse", "jitter_ambient", "jitter_azimuth")
FAILED = 1e3  # the search's objective for a percept that is missing (flag != 0, NaN)
OUTSIDE_INV = -1.0  # the search's fitness of a point outside Inv: below every percept's
MAX_PROPOSALS = 20  # points the search may propose per render of its budget
NOT_UNIFORM = ("The witnesses are the worst percepts a search found, not uniform samples of "
               "the cell: no precision estimate or envelope counts them.")
OBJECTIVE = ("||z - (A z* + b)|| / r in the abstraction's norm (> 1: outside the safe ball); "
             "a failed perception (flag != 0, objective null) or a percept outside the "
             "percept domain Z is outside whatever its distance")


class Sensor(Protocol):
    """Images and percepts for states: ``RenderSensor`` renders and runs the CNN; a test may
    give percepts of its own (``images`` None)."""

    record: dict[str, Any]
    has_jitter: bool

    def sense(self, states: np.ndarray, env: str, seeds: np.ndarray,
              jitter: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(z (n, 2), flags (n,), images (n, H, W, 3) or None)``."""
        ...


@dataclass(frozen=True)
class CornersConfig:
    """``budget``: renders per pair for the search (and as many uniform draws);
    ``pairs``: without ``cells``, how many (cell, environment) pairs to search, the lowest
    measured precision first; ``popsize``: CMA-ES's population (None: cma's default,
    4 + 3 ln D, 9 for six axes); ``sigma0``: its first step, a share of each axis's range;
    ``patience``: generations without a new worst before it starts again from a random
    point of the box, while no percept has left the ball (0: never). The defaults 5, 0.5
    and 3 (a first generation spread over the whole box, about eight generations in 40
    renders, a restart where it settles) found failures more often than cma's 9 and 0.3
    without restarts on AgBot cells in a small seeded trial (docs/corners.md)."""

    budget: int = 40
    seed: int = 0
    pairs: int = 4
    popsize: int | None = 5
    sigma0: float = 0.5
    patience: int = 3

    def checked(self) -> CornersConfig:
        for name in ("budget", "pairs"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ExplorerError(f"bad {name} {value!r}: at least 1")
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ExplorerError(f"bad seed {self.seed!r}: a whole number >= 0")
        if self.popsize is not None and (int(self.popsize) != self.popsize or self.popsize < 2):
            raise ExplorerError(f"bad popsize {self.popsize!r}: at least 2")
        if isinstance(self.patience, bool) or int(self.patience) != self.patience \
                or self.patience < 0:
            raise ExplorerError(f"bad patience {self.patience!r}: a whole number >= 0")
        if not 0 < float(self.sigma0) <= 1:
            raise ExplorerError(f"bad sigma0 {self.sigma0!r}: in (0, 1]")
        return self


# ------------------------------------------------------------------ which pairs
def measured_precision(abstraction: Abstraction, cell: CellRecord, env: str) -> float | None:
    """The lowest precision the abstraction records for the cell in ``env``: from test sets
    of that environment where there are any, else from those of every environment."""
    from explorer.scene import env_matches, parse_selection

    summaries = abstraction.data.get("precision") or {}
    specific, general = [], []
    for name, entry in cell.precision.items():
        value = entry.get("value") if isinstance(entry, dict) else entry
        if value is None:
            continue
        selection = (summaries.get(name) or {}).get("env")
        if not selection:
            general.append(float(value))
        elif env_matches(env, parse_selection(selection)):
            specific.append(float(value))
    values = specific or general
    return min(values) if values else None


def choose_pairs(abstraction: Abstraction, envs: Sequence[str], cells: Sequence[str] | None,
                 count: int) -> list[tuple[CellRecord, str, float | None]]:
    """``(cell, environment, measured precision)`` to search: the given cells ("i,j") in
    every environment, or the ``count`` pairs of cells with a ball and the lowest measured
    precision (unmeasured ones last; environments that tie within a cell spread over the
    cells); never a cell without a ball."""
    if cells:
        chosen = []
        for key in cells:
            try:
                index = tuple(int(k) for k in key.split(","))
            except ValueError:
                raise ExplorerError(f"bad cell {key!r}: expected i,j") from None
            cell = abstraction.cells[abstraction.position(index)]
            if not cell.has_ball:
                raise ExplorerError(f"cell {key} has no certified ball: there is nothing to "
                                    "search outside of")
            chosen += [(cell, env, measured_precision(abstraction, cell, env)) for env in envs]
        return chosen
    # Where a cell's environments tie (their precision comes from a test set of every
    # environment), one of them goes before a second one of any cell, the first one
    # rotating with the cell's position: a few pairs then cover more cells and every
    # environment, not the lowest cell's environments in label order.
    ranked, tie_rank = [], []
    for position, cell in enumerate(abstraction.cells):
        if not cell.has_ball:
            continue
        seen: dict[float | None, int] = {}
        for i in range(len(envs)):
            env = envs[(position + i) % len(envs)]
            value = measured_precision(abstraction, cell, env)
            ranked.append((cell, env, value))
            tie_rank.append(seen.get(value, 0))
            seen[value] = seen.get(value, 0) + 1
    if not ranked:
        raise ExplorerError("the abstraction has no cell with a certified ball: there is "
                            "nothing to search outside of")
    order = sorted(range(len(ranked)), key=lambda k: (ranked[k][2] is None, tie_rank[k],
                                                      ranked[k][2] or 0.0, k))
    return [ranked[k] for k in order[:count]]


# ------------------------------------------------------------------ one pair
@dataclass
class Evaluations:
    """Every render of one method on one pair, in order."""

    states: list[np.ndarray]
    seeds: list[int]
    jitter: list[np.ndarray | None]
    z: list[np.ndarray]
    flags: list[int]
    objective: list[float]       # NaN: no percept
    outside: list[bool]
    images: list[np.ndarray | None]

    @classmethod
    def empty(cls) -> Evaluations:
        return cls([], [], [], [], [], [], [], [])

    def worst(self) -> int:
        """The render furthest outside: outside first, then the largest objective."""
        keys = [(o, math.inf if math.isnan(v) else v) for o, v in zip(self.outside,
                                                                      self.objective)]
        return max(range(len(keys)), key=lambda k: (keys[k], -k))


def search_axes(has_jitter: bool) -> tuple[str, ...]:
    """The axes of the search box: the state, and the lighting jitter where the scene has it."""
    return STATE_AXES + (JITTER_AXES if has_jitter else ())


class Pair:
    """A (cell, environment) pair: its search box and the ball test of its percepts."""

    def __init__(self, abstraction: Abstraction, cell: CellRecord, env: str, system: Any,
                 sensor: Sensor,
                 in_inv: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        """``in_inv``: states (n, 3) -> whether each lies in Inv
        (``explorer.abstraction.precision.inv_membership``; None: the decrease form, every
        state of the cell counts)."""
        self.abstraction, self.cell, self.env = abstraction, cell, env
        self.system, self.sensor, self.in_inv = system, sensor, in_inv
        (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
        lo = [ylo, tlo, float(system.x_range[0])]
        hi = [yhi, thi, float(system.x_range[1])]
        if sensor.has_jitter:
            lo, hi = lo + [-1.0] * 3, hi + [1.0] * 3
        self.lo, self.hi = np.array(lo), np.array(hi)
        self.axes = search_axes(sensor.has_jitter)

    def evaluate(self, states: np.ndarray, seeds: np.ndarray, jitter: np.ndarray | None,
                 into: Evaluations) -> np.ndarray:
        """Sense the states and add them to ``into``; the objective of each (NaN: none)."""
        z, flags, images = self.sensor.sense(states, self.env, seeds, jitter)
        z, flags = np.asarray(z, float).reshape(-1, 2), np.asarray(flags).reshape(-1)
        truths = self.system.ground_truth(states)
        inside = self.cell.contains(truths, z, self.abstraction.norm,
                                    self.abstraction.percept_domain) & (flags == 0)
        distance = norm_of(z - self.cell.centres(truths), self.abstraction.norm)
        with np.errstate(invalid="ignore"):
            objective = np.where(  # type: ignore[arg-type]
                (flags == 0) & np.isfinite(distance), distance / float(self.cell.radius), np.nan)
        for k in range(len(states)):
            into.states.append(states[k])
            into.seeds.append(int(seeds[k]))
            into.jitter.append(None if jitter is None else jitter[k])
            into.z.append(z[k])
            into.flags.append(int(flags[k]))
            into.objective.append(float(objective[k]))
            into.outside.append(not bool(inside[k]))
            into.images.append(None if images is None else images[k])
        return objective

    def points(self, unit: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """States (n, 3) [x, y, theta] and jitter draws (n, 3) or None of points in the unit
        box."""
        values = self.lo + np.clip(unit, 0.0, 1.0) * (self.hi - self.lo)
        states = values[:, [2, 0, 1]]
        return states, (values[:, 3:] if self.sensor.has_jitter else None)

    def search(self, budget: int, seed: int, config: CornersConfig) -> Evaluations:
        """CMA-ES over the unit box, seeded by ``seed`` and the pair, started again from a
        random point after ``config.patience`` generations without a new worst while no
        percept has left the ball; ``budget`` renders (the last generation cut to fit)."""
        import cma

        rng = np.random.default_rng(np.random.SeedSequence([seed, self._key()]))
        options: dict[str, Any] = {
            "bounds": [0.0, 1.0], "seed": math.nan, "verbose": -9, "verb_disp": 0,
            "verb_log": 0, "randn": lambda *shape: rng.standard_normal(shape)}
        if config.popsize is not None:
            options["popsize"] = int(config.popsize)
        start = np.full(len(self.axes), 0.5)
        es = cma.CMAEvolutionStrategy(start, float(config.sigma0), options)
        done = Evaluations.empty()
        best, stale = -math.inf, 0
        proposed = 0
        while len(done.states) < budget and proposed < MAX_PROPOSALS * budget:
            unit = np.asarray(es.ask(), float)
            proposed += len(unit)
            states, jitter = self.points(unit)
            render = np.ones(len(unit), bool) if self.in_inv is None else self.in_inv(states)
            room = budget - len(done.states)
            cut = int(render.sum()) > room  # the last generation, cut to fit the budget
            render &= np.cumsum(render) <= room
            fitness = np.full(len(unit), OUTSIDE_INV)
            if render.any():
                objective = self.evaluate(states[render], np.full(int(render.sum()), -1,
                                                                  np.int64),
                                          None if jitter is None else jitter[render], done)
                fitness[render] = np.where(np.isnan(objective), FAILED, objective)
            stale = 0 if fitness.max() > best else stale + 1
            best = max(best, float(fitness.max()))
            if config.patience and not any(done.outside) and (stale >= config.patience
                                                              or es.stop()):
                # settled where the CNN is good: start again from a random point of the box
                # (once outside the ball, it stays to find the worst there)
                es = cma.CMAEvolutionStrategy(rng.uniform(0.0, 1.0, len(self.axes)),
                                              float(config.sigma0), options)
                stale = 0
            elif not cut:
                es.tell(list(unit), list(-fitness))
        return done

    def uniform(self, budget: int, seed: int) -> Evaluations:
        """``budget`` draws as the envelope renders a pair's test images
        (``explorer.envelope.render.pair_image``), their lighting jitter from their seeds."""
        from explorer.scene import load_spec

        space = load_spec(self.system.scene).space.restrict(self.env)
        partition_cell = self.abstraction.partition().cells[self.abstraction.position(
            self.cell.index)]
        draws = [pair_image(seed, self.env, partition_cell, k, self.system.x_range, space,
                            self.in_inv) for k in range(budget)]
        seeds = np.array([d[0] for d in draws], np.int64)
        states = np.array([d[1:4] for d in draws])
        done = Evaluations.empty()
        self.evaluate(states, seeds, None, done)
        return done

    def _key(self) -> int:
        text = ",".join(str(i) for i in self.cell.index) + "|" + self.env
        return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")


# ------------------------------------------------------------------ the study
class RenderSensor:
    """Renders each state in the system's scene and perceives it with the model
    (``model``, ``weights``, ``model_config`` as ``explorer perceive`` takes them), one
    image at a time by default: a witness's percept is then its image's alone (a batch's
    float32 kernels move a percept by about 1e-8)."""

    def __init__(self, system: Any, *, model: str | None = None, weights: str | None = None,
                 model_config: Any = None, batch_size: int = 1) -> None:
        from explorer.perception.models import cached_model
        from explorer.scene import load_scene
        from explorer.systems import require_scene

        self.system_spec = system.source or system.name
        self.has_jitter = load_scene(require_scene(system, "explorer corners")).has_jitter
        self.model = cached_model(self.system_spec, model, weights, model_config, threads=1)
        self.record = self.model.record
        self.batch_size = int(batch_size)

    def sense(self, states: np.ndarray, env: str, seeds: np.ndarray,
              jitter: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from explorer.perception.infer import render_images

        images = render_images({"system": self.system_spec, "image_size": None,
                                "states": states, "env": [env] * len(states), "seed": seeds,
                                "jitter": jitter})
        z, flags = self.model.perceive(images, batch_size=self.batch_size)
        return z, flags, images


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_")[:60] or "env"


def _number(value: float) -> float | None:
    return None if not math.isfinite(value) else float(f"{value:.10g}")


def _summary(done: Evaluations, pair: Pair, method: str, position: int,
             folder: Path) -> dict[str, Any]:
    """A method's numbers on a pair and its witness (the image written to ``folder``)."""
    import cv2

    k = done.worst()
    x, y, theta = (float(v) for v in done.states[k])
    truth = pair.system.ground_truth(done.states[k][None])[0]
    witness: dict[str, Any] = {
        "x": x, "y": y, "theta": theta, "env": pair.env,
        "seed": done.seeds[k] if done.seeds[k] >= 0 else None,
        "jitter": None if done.jitter[k] is None else [float(u) for u in done.jitter[k]],
        "d": _number(done.z[k][0]), "psi": _number(done.z[k][1]), "flag": done.flags[k],
        "d_true": float(truth[0]), "psi_true": float(truth[1]),
        "objective": _number(done.objective[k]), "outside": done.outside[k], "render": k + 1,
        "image": None}
    if done.images[k] is not None:
        name = (f"{IMAGES}/{position}_{'-'.join(map(str, pair.cell.index))}_"
                f"{_slug(pair.env)}_{method}.png")
        ok, data = cv2.imencode(".png", np.ascontiguousarray(done.images[k][..., ::-1]))
        if not ok:
            raise ExplorerError(f"cannot encode the witness image {name}")
        atomic_write_bytes(folder / name, data.tobytes())
        witness["image"] = name
    failures = [i for i, o in enumerate(done.outside) if o]
    finite = [v for v in done.objective if not math.isnan(v)]
    return {"renders": len(done.states), "failures": len(failures),
            "first_failure": failures[0] + 1 if failures else None,
            "worst": _number(max(finite)) if finite else None, "witness": witness}


def run_corners(abstraction_path: str | Path, out: str | Path,
                config: CornersConfig = CornersConfig(), *, envs: Sequence[str] | None = None,
                cells: Sequence[str] | None = None, sensor: Sensor | None = None,
                model: str | None = None, weights: str | None = None, model_config: Any = None,
                progress: Any = None) -> dict[str, Any]:
    """Search each chosen (cell, environment) pair; write ``out/corners.json`` and
    ``out/images``; returns the document.

    ``envs``: environment selections (``field=baby``; None: every label of the scene);
    ``sensor``: the images and percepts (default ``RenderSensor`` with ``model``,
    ``weights``, ``model_config``); ``progress``: called with each pair's record."""
    from explorer.abstraction.precision import inv_membership
    from explorer.scene import load_spec
    from explorer.systems import require_scene, system_for_document, system_record

    config = config.checked()
    abstraction = Abstraction.read(abstraction_path)
    system = system_for_document(abstraction.data, None, "the abstraction")
    in_inv = inv_membership(abstraction)  # the balls hold in Inv only: search and draw there
    space = load_spec(require_scene(system, "explorer corners")).space
    labels: list[str] = []
    for selection in envs or [None]:
        for label in (space.restrict(selection) if selection else space).labels():
            if label not in labels:
                labels.append(label)
    chosen = choose_pairs(abstraction, labels, cells, config.pairs)
    if sensor is None:
        sensor = RenderSensor(system, model=model, weights=weights, model_config=model_config)
    folder = Path(out)
    (folder / IMAGES).mkdir(parents=True, exist_ok=True)
    rows = []
    for position, (cell, env, precision) in enumerate(chosen):
        pair = Pair(abstraction, cell, env, system, sensor, in_inv)
        row = {"cell": ",".join(map(str, cell.index)), "environment": env,
               "measured_precision": precision, "radius": radius_to_json(cell.radius),
               "search": _summary(pair.search(config.budget, config.seed, config), pair,
                                  "search", position, folder),
               "uniform": _summary(pair.uniform(config.budget, config.seed), pair,
                                   "uniform", position, folder)}
        rows.append(row)
        if progress is not None:
            progress(row)
    document = {
        "schema": SCHEMA,
        "settings": asdict(config),
        "abstraction": {"path": str(Path(abstraction_path).resolve()),
                        "hash": file_hash(abstraction_path)},
        "system": system_record(system),
        "model": sensor.record,
        "search_space": list(search_axes(sensor.has_jitter)),
        "objective": OBJECTIVE,
        "not_uniform": NOT_UNIFORM,
        "search": ("CMA-ES (cma) over the unit box of the search space, seeded by the seed "
                   "and the pair, started again from a random point after patience "
                   "generations without a new worst while no percept has left the ball; "
                   "budget renders per pair, its last generation cut to fit; in a sublevel "
                   "form points outside Inv get the lowest fitness and are not rendered"),
        "uniform": ("as many draws as explorer envelope renders them: image k's seed from "
                    "the seed, the environment, the cell and k; its state uniform in the cell "
                    "(in a sublevel form, in its part of Inv) and x_range; its lighting "
                    "jitter from its seed"),
        "pairs": rows,
    }
    write_json(folder / JSON_FILE, document)
    return document
