"""The real closed loop: render the camera image of each state, run the CNN, control, step.

Per step and trajectory: ``scene.render(state, env, seed)`` (the trajectory's seed fixes its
lighting jitter, constant along the trajectory), the perception model (the shipped CNN or
``--model SPEC``, loaded by ``explorer.perception.models`` as ``explorer perceive`` loads
it, and checked on a few rendered images before the first job), the system's controller
and dynamics (``System.step``).

Flagged percepts: when the CNN finds no lane or row (flag != 0, percept NaN) the controller
holds the last unflagged percept of that trajectory; before the first one it gets z = (0, 0)
(on the centre line and aligned: both Stanley laws then steer straight). Every flagged step
is recorded (``flagged``) and counted in the summary.

Work goes through ``explorer.executor`` in jobs of one environment and at most ``CHUNK``
trajectories (a fixed size, so the CNN sees the same batches whatever ``jobs`` is: same
seed, same bytes). Each worker keeps its pybullet worlds and its CNN across jobs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from explorer.closedloop.balls import Balls
from explorer.closedloop.trajectories import Trajectories
from explorer.systems import System

CHUNK = 8
HOLD_POLICY = (
    "flagged percepts (no lane or row found) are replaced by the trajectory's last unflagged "
    "percept; before the first one by z = (0, 0), which steers straight"
)


def _model(job: dict[str, Any]) -> Any:
    """The job's perception model, loaded once per process."""
    from explorer.perception import passive_openmp

    passive_openmp()  # before torch loads (workers are fresh processes)
    from explorer.perception.models import cached_model

    # one thread per worker: workers share the cores, and a fixed thread count keeps
    # the CNN's arithmetic the same in every run
    return cached_model(job["system"], job.get("model"), job["weights"],
                        job.get("model_config"), threads=1)


def real_chunk(job: dict[str, Any]) -> dict[str, Any]:
    """One job (runs in a worker): ``len(job["x0"])`` trajectories in environment ``env``.

    Returns ``states`` (n, T+1, 3), ``percepts`` (n, T, 2) (what the controller used),
    ``flagged`` (n, T) and the wall and CPU seconds.
    """
    from explorer.scene import load_scene
    from explorer.systems import get_system

    start, cpu = time.perf_counter(), time.process_time()
    system = get_system(job["source"])
    scene = load_scene(system.scene)
    pipe = _model(job)
    env, seeds, steps = job["env"], job["seeds"], int(job["steps"])
    x0 = np.asarray(job["x0"], dtype=float).reshape(-1, 3)
    n = len(x0)
    states = np.empty((n, steps + 1, 3))
    percepts = np.empty((n, steps, 2))
    flagged = np.zeros((n, steps), bool)
    held = np.zeros((n, 2))  # z = (0, 0) until the first unflagged percept
    states[:, 0] = x0
    for t in range(steps):
        images = np.stack([scene.render(s, env, seed) for s, seed in zip(states[:, t], seeds)])
        z, flags = pipe.perceive(images, batch_size=max(n, 1))
        ok = (np.asarray(flags) == 0) & np.isfinite(z).all(axis=1)
        held[ok] = z[ok]
        flagged[:, t] = ~ok
        percepts[:, t] = held
        states[:, t + 1] = system.step(states[:, t], held)
    return {
        "states": states,
        "percepts": percepts,
        "flagged": flagged,
        "seconds": time.perf_counter() - start,
        "cpu_seconds": time.process_time() - cpu,
    }


def trajectory_seed(seed: int, env_index: int, row: int) -> int:
    """The rendering seed (lighting jitter) of real trajectory ``row`` in environment k."""
    state = np.random.SeedSequence(int(seed), spawn_key=(11, int(env_index), int(row)))
    return int(state.generate_state(1, np.uint64)[0] >> np.uint64(1))


def real_loop(
    system: System,
    balls: Balls,
    x0: np.ndarray,
    envs: list[str],
    steps: int,
    *,
    seed: int = 0,
    cell: np.ndarray | None = None,
    executor: Any = None,
    weights: str | None = None,
    progress: Callable[[int], None] | None = None,
    invariant: str | None = None,
    model: str | None = None,
    model_config: str | None = None,
) -> tuple[Trajectories, dict[str, Any]]:
    """Every state of ``x0`` (n, 3) in every environment of ``envs``: n * len(envs) rows,
    environment-major. Returns the trajectories and timings (wall, CPU, steps per second).

    ``executor``: an ``explorer.executor`` executor (default: this process).
    ``progress(k)`` is called with the number of trajectories each finished job ran.
    ``model``, ``model_config``, ``weights``: the perception model (``explorer perceive
    --model``; None: the shipped CNN), checked here before any job starts.
    """
    from explorer.executor import LocalExecutor
    from explorer.perception.check import check_model

    # workers load the system again from its source, the model registry too
    source = system.source or system.name
    model_job = {"system": source, "source": source,
                 "model": model, "model_config": model_config, "weights": weights}
    check_model(_model(model_job), source)  # a broken model fails now, in one line

    invariant = invariant or balls.abstraction.invariant
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    n = len(x0)
    jobs = []
    for e, env in enumerate(envs):
        for lo in range(0, n, CHUNK):
            rows = range(lo, min(n, lo + CHUNK))
            jobs.append({
                **model_job, "env": env, "steps": int(steps),
                "x0": x0[lo:rows.stop].tolist(),
                "seeds": [trajectory_seed(seed, e, r) for r in rows],
                "offset": e * n + lo,
            })
    total = n * len(envs)
    states = np.empty((total, steps + 1, 3))
    percepts = np.empty((total, steps, 2))
    flagged = np.zeros((total, steps), bool)
    start = time.perf_counter()
    cpu = 0.0
    executor = executor or LocalExecutor(1)
    for k, result in executor.as_completed(real_chunk, jobs):
        rows = slice(jobs[k]["offset"], jobs[k]["offset"] + len(jobs[k]["x0"]))
        states[rows], percepts[rows] = result["states"], result["percepts"]
        flagged[rows] = result["flagged"]
        cpu += result["cpu_seconds"]
        if progress:
            progress(len(jobs[k]["x0"]))
    wall = time.perf_counter() - start
    flat = states[:, :-1].reshape(-1, 3)
    status = balls.status(balls.locate(flat)).reshape(total, steps)
    in_ball = balls.contains(system, flat, percepts.reshape(-1, 2)).reshape(total, steps)
    in_partition = (balls.locate(states.reshape(-1, 3)) >= 0).reshape(total, steps + 1).all(1)
    env_index = np.repeat(np.arange(len(envs), dtype=np.int64), n)
    cells = None if cell is None else np.tile(np.asarray(cell, np.int64), len(envs))
    trajectories = Trajectories.build(
        "real", system, invariant, states, percepts, status, in_ball=in_ball, flagged=flagged,
        in_partition=in_partition, cell=cells, env=env_index,
        note=f"render + CNN in the loop; {HOLD_POLICY}",
    )
    timing = {
        "trajectories": total,
        "steps": total * steps,
        "wall_seconds": wall,
        "cpu_seconds": cpu,
        "steps_per_second": total * steps / wall if wall > 0 else None,
        "jobs": getattr(executor, "jobs", 1),
    }
    return trajectories, timing
