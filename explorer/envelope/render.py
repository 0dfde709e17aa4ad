"""The envelope without a pool: test images rendered and perceived where they are worth most.

Image k of the pair (cell, environment) has its own seed, from the run's seed, the
environment label, the cell's index and k (:func:`image_seed`), and from it its state,
uniform in the cell (``explorer.data.draw_sample`` with the environment fixed), so every
image is re-renderable from its record. For a sublevel-form abstraction (V1's Inv_c, or a
certificate's Inv) the state is uniform in the cell's part of Inv: a draw outside Inv is
replaced by the next redraw's seed (rejection sampling; only states of Inv count towards
precision, so none is rendered for nothing). The rendered rows, percepts filled, are a samples
folder ``DIR/rendered`` (written after every round, before the state that counts them), so a
resumed run renders nothing twice; images go through the same render-and-perceive function
as ``explorer perceive``. An image's seed fixes its state and scene, so another envelope's
rendered folder of the same system, model, seed and image size holds the same images for
the environments both cover: ``reuse`` takes those rows instead of rendering them again
(the GEM's two-lane test set is a part of its all-roads one).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.model import Abstraction
from explorer.envelope.study import Pairs, build_pairs
from explorer.errors import ExplorerError
from explorer.samples import Samples, concat, read_samples, write_samples

RENDERED = "rendered"
MAX_DRAWS = 1000  # draws per image in search of a state of Inv: a cell whose part of Inv
                  # is far below a thousandth of it is an error, not a silent gap in evidence


def image_seed(seed: int, env: str, index: tuple[int, ...], k: int, redraw: int = 0) -> int:
    """The seed of image ``k`` of a pair (``redraw``: its draw after ``redraw`` states
    outside Inv): 63 bits from ``SeedSequence``."""
    label = int.from_bytes(hashlib.sha256(env.encode()).digest()[:4], "little")
    key = (label, len(index), *(int(i) for i in index), int(k)) + ((int(redraw),) if redraw
                                                                    else ())
    state = np.random.SeedSequence(int(seed), spawn_key=key).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


def pair_image(seed: int, env: str, cell: Any, k: int, x_range: Any, space: Any,
               in_inv: Callable[[np.ndarray], np.ndarray] | None = None,
               ) -> tuple[int, float, float, float, str]:
    """Image ``k`` of the pair (``cell``, ``env``) as the envelope renders it: its seed
    (:func:`image_seed`) and, from it, ``(x, y, theta, label)`` uniform in the cell and
    ``x_range`` with the environment fixed (``space``: the scene's space restricted to it).
    ``in_inv``: states (n, 3) [x, y, theta] -> whether each lies in Inv
    (``explorer.abstraction.precision.inv_membership``); a draw outside it is replaced by
    the next redraw's (None: every draw is kept, the decrease form)."""
    from explorer.data import draw_sample

    for redraw in range(MAX_DRAWS if in_inv is not None else 1):
        image = image_seed(seed, env, cell.index, k, redraw)
        drawn = draw_sample(image, cell, x_range, space)
        if in_inv is None or in_inv(np.array([drawn[:3]], float))[0]:
            return (image, *drawn)
    raise ExplorerError(f"cell {cell.key}: no state of the invariant set in {MAX_DRAWS} "
                        "uniform draws in the cell; its part of Inv is too small to sample "
                        "(give a --pool, or a partition whose cells lie in Inv)")


class RenderSource:
    """Renders each pair's images on demand into ``DIR/rendered`` (``folder``: another name).

    ``env``: an environment selection (``road=2lane``; None: every label of the scene);
    ``model``, ``weights``, ``model_config``: the perception model, as ``explorer perceive``
    takes them (None: the system's shipped CNN); ``image_size``: "WxH" renders (None: the
    camera's); ``jobs``, ``scheduler``: where each round's chunks of at most ``batch_size``
    images are rendered and perceived (``explorer.executor``; the chunks do not depend on them, so
    neither do the percepts); ``manifest``: more fields for the samples folder's manifest
    (``explorer run --adaptive`` describes its test set there); ``reuse``: rendered folders
    of other envelopes with the same settings but other environments, whose rows of the
    same image seed are taken instead of rendered (their percepts came from another batch
    of the same model: equal to a fresh render's within float32 rounding)."""

    fixed_design = False

    def __init__(self, env: str | list[str] | None = None, *, model: str | None = None,
                 weights: str | None = None, model_config: Any = None,
                 batch_size: int = 32, image_size: tuple[int, int] | None = None,
                 jobs: int = 1, scheduler: Any = None, folder: str = RENDERED,
                 manifest: dict[str, Any] | None = None,
                 reuse: tuple[str | Path, ...] = ()) -> None:
        self.env, self.model, self.weights = env, model, weights
        self.reuse = tuple(Path(folder) for folder in reuse)
        self.model_config, self.batch_size = model_config, int(batch_size)
        self.image_size = None if image_size is None else list(image_size)
        self.jobs, self.scheduler, self.name = jobs, scheduler, folder
        self.manifest = dict(manifest or {})

    def open(self, abstraction: Abstraction, seed: int, folder: Path) -> tuple[Pairs, dict]:
        from explorer.abstraction.precision import inv_membership
        from explorer.perception.models import cached_model
        from explorer.scene import load_spec
        from explorer.systems import require_scene, system_for_document, system_record

        self.abstraction, self.seed, self.folder = abstraction, int(seed), folder / self.name
        self.system = system_for_document(abstraction.data, None, "the abstraction")
        self.in_inv = inv_membership(abstraction)  # the states precision counts
        space = load_spec(require_scene(self.system, "explorer envelope")).space
        self.envs = space.restrict(self.env).labels() if self.env else space.labels()
        self.spaces = {env: space.restrict(env) for env in self.envs}
        self.perception = cached_model(self.system.source or self.system.name, self.model,
                                       self.weights, self.model_config, threads=1)
        self.settings = {"system": system_record(self.system),
                         "model": self.perception.record, "envs": self.envs, "seed": self.seed}
        if self.image_size is not None:  # absent for the camera's own size
            self.settings["image_size"] = self.image_size
        self.reuse_table, self.reuse_rows, self.reuse_record = self._reusable()
        keyed = {**self.settings, "reuse": self.reuse_record}
        digest = hashlib.sha256(json.dumps(keyed, sort_keys=True).encode()).hexdigest()
        self.record = {"path": str(self.folder.resolve()), "hash": f"sha256:{digest}",
                       "rendered": True, "envs": self.envs}
        self.table = Samples.empty()
        if (self.folder / "manifest.json").is_file():
            self.table, manifest = read_samples(self.folder)
            if manifest.get("envelope_render") != self.settings:
                raise ExplorerError(f"{self.folder} holds images of other settings; give "
                                    "another --out folder, or delete it to start again")
        return self._pairs(), self.record

    def caps(self, pairs: Pairs, budget: int) -> np.ndarray:
        return np.full(len(pairs), budget, np.int64)

    def _reusable(self) -> tuple[Samples, dict[int, int], list[str]]:
        """The ``reuse`` folders' rows of this source's environments, their row by image
        seed, and the folders' content hashes (part of this source's hash)."""
        tables, hashes = [], []
        for folder in self.reuse:
            table, manifest = read_samples(folder)
            theirs = {k: v for k, v in (manifest.get("envelope_render") or {}).items()
                      if k != "envs"}
            if theirs != {k: v for k, v in self.settings.items() if k != "envs"}:
                raise ExplorerError(f"{folder} holds images of another system, model, seed "
                                    "or image size: none of them can be reused here")
            hashes.append(str(manifest.get("content_hash")))
            tables.append(table.take(np.flatnonzero(np.isin(table.env, self.envs))))
        table = concat(tables) if tables else Samples.empty()
        by_seed: dict[int, int] = {}
        for row, seed in enumerate(table.seed.tolist()):
            by_seed.setdefault(int(seed), row)
        return table, by_seed, hashes

    def _pairs(self) -> Pairs:
        return build_pairs(self.abstraction, self.table, None, self.envs)

    def grow(self, pairs: Pairs, images: np.ndarray) -> Pairs:
        """The pairs with at least ``images[k]`` rows each, rendering the missing ones."""
        partition = self.abstraction.partition()
        new: list[dict[str, Any]] = []
        for k in np.flatnonzero(images > np.array([len(o) for o in pairs.outcomes])):
            position = k // len(self.envs)
            cell, env = partition.cells[position], pairs.envs[k]
            for j in range(len(pairs.outcomes[k]), int(images[k])):
                seed, x, y, theta, label = pair_image(self.seed, env, cell, j,
                                                      self.system.x_range, self.spaces[env],
                                                      self.in_inv)
                new.append({"cell": cell.key, "x": x, "y": y, "theta": theta, "env": label,
                            "seed": seed})
        if not new:
            return pairs
        fresh = [r for r in new if r["seed"] not in self.reuse_rows]
        taken = [self.reuse_rows[r["seed"]] for r in new if r["seed"] in self.reuse_rows]
        rows = concat([self._rows(fresh) if fresh else Samples.empty(),
                       self.reuse_table.take(np.asarray(taken, np.int64))])
        # back into the order of ``new``: the rendered rows first, then the reused ones
        position = {int(seed): k for k, seed in enumerate(rows.seed.tolist())}
        self.table = concat([self.table, rows.take([position[r["seed"]] for r in new])])
        from explorer.perception.infer import perception_manifest
        from explorer.systems import system_record

        write_samples(self.folder, self.table, {
            **self.manifest, "system": self.system.name,
            "system_record": system_record(self.system), "split": "test",
            **({} if self.image_size is None else {"image_size": self.image_size}),
            "perception": perception_manifest(self.system.name, self.perception),
            "envelope_render": self.settings,
            **({"reused": {"from": self.reuse_record, "rows": self.reused_count()}}
               if self.reuse else {})})
        return self._pairs()

    def reused_count(self) -> int:
        """Rows of this source's table taken from the ``reuse`` folders, not rendered."""
        return int(np.isin(self.table.seed, list(self.reuse_rows)).sum())

    def _rows(self, new: list[dict[str, Any]]) -> Samples:
        """The rows ``new`` (cell, state, environment, seed), rendered and perceived."""
        states = np.array([[r["x"], r["y"], r["theta"]] for r in new])
        envs = np.array([r["env"] for r in new])
        z, flags = self._render_and_perceive(states, envs,
                                             np.array([r["seed"] for r in new], np.int64))
        truth = self.system.ground_truth(states)
        return Samples.from_columns(
            split="test", cell=[r["cell"] for r in new], x=states[:, 0], y=states[:, 1],
            theta=states[:, 2], env=envs, d_true=truth[:, 0], psi_true=truth[:, 1],
            d=z[:, 0], psi=z[:, 1], seed=[r["seed"] for r in new], flag=flags)

    def _render_and_perceive(self, states: np.ndarray, envs: np.ndarray,
                             seeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A round's images in equal chunks of at most ``batch_size`` (one batch of the
        model each; equal, so that the workers finish a round together)."""
        from explorer.executor import get_executor
        from explorer.perception.infer import render_and_perceive

        n = len(states)
        z, flags = np.empty((n, 2)), np.empty(n, np.int32)
        size = -(-n // -(-n // self.batch_size))  # ceil(n / the number of chunks)
        parts = [slice(k, k + size) for k in range(0, n, size)]
        work = [{"system": self.system.source or self.system.name, "model": self.model,
                 "model_config": self.model_config, "weights": self.weights,
                 "image_size": self.image_size, "batch_size": self.batch_size,
                 "states": states[part], "env": envs[part], "seed": seeds[part]}
                for part in parts]
        with get_executor(self.jobs, self.scheduler) as executor:
            for j, (zj, fj) in executor.as_completed(render_and_perceive, work):
                z[parts[j]], flags[parts[j]] = zj, fj
        return z, flags
