"""Closed-loop trajectories: one record type for every mode, and its ``.npz`` file.

``trajectories.npz`` (written by ``explorer loop``; deterministic bytes) holds N rows,
every mode's trajectories one after another:

    states     (N, T+1, 3) float64   x, y, theta at steps 0..T
    percepts   (N, T, 2)   float64   the percept (d, psi) the controller used at each step
    status     (N, T)      int8      where the state was (balls.STATUS_NAMES: 0 certified
                                     ball, 1 radius inf, 2 no certified radius, 3 outside)
    in_ball    (N, T)      bool      the percept lay in the current cell's safe ball
    flagged    (N, T)      bool      real loop: the CNN flagged the image (percept held)
    margin     (N, T)      float64   V(m*(x_t)) - V(m*(x_t+1)): >= 0 where V did not grow
    unsafe     (N,)        bool      some state lies in the unsafe set
    in_partition (N,)      bool      every state lies in the partition
    mode, env, cell (N,)   int64     index into ``modes``, ``envs`` (-1: no environment,
                                     the abstract loops) and ``cell_keys`` (start cell)
    modes, envs, cell_keys, status_names   str arrays;  system, invariant  str;  dT  float

``read_trajectories`` gives one ``Trajectories`` per mode, which ``explorer.ui`` draws
(``Viewer3D`` and the trajectory plots read ``states`` and ``unsafe``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from explorer.closedloop.balls import OUTSIDE, STATUS_NAMES
from explorer.errors import ExplorerError
from explorer.systems import System


@dataclass
class Trajectories:
    """Trajectories of one mode: ``states`` (N, T+1, 3), ``percepts`` (N, T, 2), ...

    Build with ``Trajectories.build``, which fills the safety flags from the system.
    """

    mode: str
    states: np.ndarray
    unsafe: np.ndarray
    percepts: np.ndarray | None = field(default=None, repr=False)
    status: np.ndarray | None = field(default=None, repr=False)  # (N, T) int8
    in_ball: np.ndarray | None = field(default=None, repr=False)
    flagged: np.ndarray | None = field(default=None, repr=False)
    margin: np.ndarray | None = field(default=None, repr=False)
    in_partition: np.ndarray | None = field(default=None, repr=False)
    cell: np.ndarray | None = field(default=None, repr=False)  # start cell position
    env: np.ndarray | None = field(default=None, repr=False)  # environment index, -1: none
    note: str = ""

    @classmethod
    def build(
        cls,
        mode: str,
        system: System,
        invariant: str,
        states: np.ndarray,
        percepts: np.ndarray,
        status: np.ndarray,
        *,
        in_ball: np.ndarray | None = None,
        flagged: np.ndarray | None = None,
        in_partition: np.ndarray | None = None,
        cell: np.ndarray | None = None,
        env: np.ndarray | None = None,
        note: str = "",
    ) -> Trajectories:
        n, steps = percepts.shape[:2]
        flat = states.reshape(-1, 3)
        unsafe = system.is_unsafe(flat).reshape(n, steps + 1).any(axis=1)
        v = system.tracking_error(invariant, system.ground_truth(flat)).reshape(n, steps + 1)
        return cls(
            mode,
            states,
            unsafe,
            percepts=percepts,
            status=status.astype(np.int8),
            in_ball=np.zeros((n, steps), bool) if in_ball is None else in_ball,
            flagged=np.zeros((n, steps), bool) if flagged is None else flagged,
            margin=v[:, :-1] - v[:, 1:],
            # without the caller's answer: from the steps' status (the last state unchecked)
            in_partition=(status != OUTSIDE).all(axis=1) if in_partition is None
            else in_partition,
            cell=np.full(n, -1, np.int64) if cell is None else np.asarray(cell, np.int64),
            env=np.full(n, -1, np.int64) if env is None else np.asarray(env, np.int64),
            note=note,
        )

    def __len__(self) -> int:
        return len(self.states)

    @property
    def outside(self) -> np.ndarray | None:
        """(N, T): the step was taken outside the partition."""
        return None if self.status is None else self.status == OUTSIDE


def write_trajectories(
    path: str | os.PathLike,
    runs: list[Trajectories],
    *,
    system: System,
    invariant: str,
    envs: list[str],
    cell_keys: list[str],
) -> str:
    """Write the runs of every mode into one ``.npz`` (atomic, deterministic); its sha256."""
    from explorer.samples import write_npz

    if not runs:
        raise ExplorerError("no trajectories to write")
    modes = [r.mode for r in runs]
    arrays = {
        "states": np.concatenate([r.states for r in runs]),
        "percepts": np.concatenate([r.percepts for r in runs]),
        "status": np.concatenate([r.status for r in runs]).astype(np.int8),
        "in_ball": np.concatenate([r.in_ball for r in runs]),
        "flagged": np.concatenate([r.flagged for r in runs]),
        "margin": np.concatenate([r.margin for r in runs]),
        "unsafe": np.concatenate([r.unsafe for r in runs]),
        "in_partition": np.concatenate([r.in_partition for r in runs]),
        "mode": np.concatenate([np.full(len(r), k, np.int64) for k, r in enumerate(runs)]),
        "env": np.concatenate([r.env for r in runs]),
        "cell": np.concatenate([r.cell for r in runs]),
        "modes": np.array(modes, dtype=str),
        "envs": np.array(envs, dtype=str) if envs else np.zeros(0, dtype="<U1"),
        "cell_keys": np.array(cell_keys, dtype=str),
        "status_names": np.array(STATUS_NAMES, dtype=str),
        "system": np.array(system.name),
        "invariant": np.array(invariant),
        "dT": np.array(float(system.constants["dT"])),
    }
    return write_npz(path, arrays)


def read_trajectories(path: str | os.PathLike) -> dict[str, Trajectories]:
    """The trajectories of each mode in a ``trajectories.npz``."""
    from explorer.samples import read_npz

    path = Path(path)
    if not path.is_file():
        raise ExplorerError(f"no trajectories file at {path}")
    try:
        data = read_npz(path)
        modes = [str(m) for m in data["modes"]]
    except (OSError, ValueError, KeyError) as error:
        raise ExplorerError(f"{path} is not a trajectories file: {error}") from None
    out = {}
    for k, mode in enumerate(modes):
        rows = data["mode"] == k
        out[mode] = Trajectories(
            mode,
            data["states"][rows],
            data["unsafe"][rows],
            percepts=data["percepts"][rows],
            status=data["status"][rows],
            in_ball=data["in_ball"][rows],
            flagged=data["flagged"][rows],
            margin=data["margin"][rows],
            in_partition=data["in_partition"][rows],
            cell=data["cell"][rows],
            env=data["env"][rows],
        )
    return out
