"""`qd bench`: what the learning loop costs on top of the engine, measured side by side.

(a) a bare engine loop: random actions, frameskip, the same buffers and pinning;
(b) the game session plus all the config's modules' rewards and features in the compiled step
    (a frozen agent acting at random);
(s) where a training step's time goes: the training loop's per-step calls (the engine's
    step and state, reading the state into arrays, the compiled step), each timed apart
    (median microseconds per step);
(c) the full training loop (agent choosing and learning, episode logging), compared with
    a bare engine loop replaying exactly the episodes and actions (c) played, just before
    and just after it (`_train_and_replay`). The engine's cost per step depends on what is
    on screen, and a learning agent does not play like random actions, so (c) against
    (a) would compare two different games; replaying the same actions on the same
    episode seeds gives the same game, step for step.
Each runs `steps` learning steps on the same map in the same process, pinned to one
core. Engine start-up is not timed (it is paid once per seed, not per step).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from qdcli.agent.build import build_agent
from qdcli.agent.modules import FeatureEncoder, build_modules, features_of
from qdcli.config import Config
from qdcli.errors import QdError
from qdcli.observation import variables_of
from qdcli.run.loop.compiled_steps import CompiledSteps, engine_step
from qdcli.world import engine
from qdcli.world.session import GameSession, resolve_wad


def _bare_game(cfg: Config, map_name: str, core: int):
    """The engine alone, with the buffers a session uses (depth + labels)."""
    m = cfg.maps[map_name]
    return engine.create_game(
        resolve_wad(m),
        m.lump,
        buttons=cfg.game.actions,
        resolution=cfg.game.resolution,
        depth=True,
        labels=True,
        episode_start_time=cfg.game.episode_start_time,
        timeout_tics=m.timeout,
        core=core,
    )


def bench_engine(cfg: Config, map_name: str, steps: int, core: int) -> float:
    """Steps/s of a bare ViZDoom loop with the session's buffers (depth + labels)."""
    game = _bare_game(cfg, map_name, core)
    rng = np.random.default_rng(0)
    n = len(cfg.game.actions)
    onehot = [[i == a for i in range(n)] for a in range(n)]
    game.set_seed(1)
    game.new_episode()
    t0 = time.perf_counter()
    for _ in range(steps):
        if game.is_episode_finished():
            game.new_episode()
        game.make_action(onehot[int(rng.integers(n))], cfg.game.frameskip)
        game.get_state()
    dt = time.perf_counter() - t0
    game.close()
    return steps / dt


def bench_session(cfg: Config, map_name: str, steps: int, core: int) -> tuple[float, float]:
    """(steps/s, median µs per step of the compiled step) of the game session with all
    the config's modules' rewards and features, acting at random (a frozen agent with ε = 1)."""
    modules = build_modules(cfg.modules, cfg.module_names, cfg.game.fov, False)
    agent = build_agent(cfg, modules, np.random.default_rng(0))
    rng = np.random.default_rng(0)
    costs = []
    with GameSession.from_config(cfg, cfg.maps[map_name], core=core) as s:
        compiled = CompiledSteps(s, modules, agent, FeatureEncoder(modules), learn=False, rng=rng)
        arrays, step_state, clock = compiled.arrays, s.step_state, time.perf_counter_ns
        t0, seed = time.perf_counter(), 1
        while len(costs) < steps:
            obs = s.new_episode(seed)
            seed += 1
            for m in modules:
                m.reset(obs)
            a = int(rng.integers(len(cfg.game.actions)))
            compiled.start(obs, a)
            while len(costs) < steps:
                state = step_state(a)
                if state is None:
                    break
                c0 = clock()
                a = engine_step(arrays, *state, 0.0, 1.0)
                costs.append(clock() - c0)
                if a < 0:
                    break
        dt = time.perf_counter() - t0
    return steps / dt, statistics.median(costs) / 1000


# A training step's stages: the engine's step and state (what the bare loop does too),
# reading the state into arrays (GameSession.step_state's Python part), the compiled step.
STAGES = ("engine", "read", "step")


def bench_stages(cfg: Config, map_name: str, steps: int, core: int) -> dict[str, float]:
    """Median µs per step of each stage of a training step (STAGES), on all the config's
    modules with the training phase's learning and exploration rates at step 0."""
    from qdcli.run.planning.plan import method_phases

    phase = method_phases(cfg, "train")[0]
    modules = build_modules(cfg.modules, phase.modules, cfg.game.fov, phase.bias)
    agent = build_agent(cfg, modules, np.random.default_rng(0))
    encoder = FeatureEncoder(modules)
    alpha, epsilon = phase.alpha.start, phase.epsilon.start
    n = len(cfg.game.actions)
    onehot = [[i == a for i in range(n)] for a in range(n)]
    clock = time.perf_counter_ns
    times: dict[str, list[int]] = {name: [] for name in STAGES}
    engine_t, read_t, step_t = times["engine"], times["read"], times["step"]
    with GameSession.from_config(cfg, cfg.maps[map_name], core=core) as s:
        game, seed, compiled = s.game, 0, CompiledSteps(s, modules, agent, encoder)
        while len(engine_t) < steps:
            obs = s.new_episode(seed)
            seed += 1
            for m in modules:
                m.reset(obs)
            a = agent.begin_episode(features_of(modules, obs), epsilon, variables=variables_of(obs))
            compiled.start(obs, a)
            while len(engine_t) < steps:
                t0 = clock()
                game.make_action(onehot[a], cfg.game.frameskip)
                state = game.get_state()
                t1 = clock()
                if state is None:
                    compiled.end(s.observe(), alpha)
                    break
                arrays = s.read_state(state)
                t2 = clock()
                a = engine_step(compiled.arrays, *arrays, alpha, epsilon)
                t3 = clock()
                engine_t.append(t1 - t0)
                read_t.append(t2 - t1)
                step_t.append(t3 - t2)
                if a < 0:
                    break
            compiled.close(ended=True)
    return {name: round(statistics.median(t) / 1000, 2) for name, t in times.items()}


class _StampedSession(GameSession):
    """A GameSession that remembers each episode's engine seed and when the first episode
    started (engine start-up excluded); nothing per step, so the loop runs as in `qd
    train`."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.seeds: list[int] = []
        self.t_first: float | None = None

    def new_episode(self, seed: int, record=None):
        if self.t_first is None:
            self.t_first = time.perf_counter()
        self.seeds.append(int(seed))
        return super().new_episode(seed, record)


class _RecordingSession(_StampedSession):
    """A _StampedSession that also remembers each episode's actions."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.actions: list[list[int]] = []

    def new_episode(self, seed: int, record=None):
        self.actions.append([])
        self._record = self.actions[-1].append
        return super().new_episode(seed, record)

    def step(self, action: int):
        self._record(action)
        return super().step(action)

    def step_state(self, action: int):
        self._record(action)
        return super().step_state(action)


def bench_training(cfg: Config, map_name: str, steps: int, core: int) -> float:
    """Steps/s of the real training loop: one seed of `qd train`, logging on, no
    evaluation, engine start-up not timed."""
    return _train(cfg, map_name, steps, core, _StampedSession)[0]


def _train_and_replay(cfg: Config, map_name: str, steps: int, core: int) -> tuple[float, float]:
    """(training steps/s, the bare engine's steps/s replaying the same episodes). The
    actions come from a first, untimed run that records them (a seed's run is
    deterministic; the timed run's episode seeds are checked against it); the timed run
    records nothing per step. The replay runs just before and just after the timed run,
    and counts both: a slow spell of a shared machine then weighs on both sides alike."""
    _, recorded = _train(cfg, map_name, steps, core, _RecordingSession)
    episodes = list(zip(recorded.seeds, recorded.actions, strict=True))
    before = _replay_seconds(cfg, map_name, episodes, core)
    rate, timed = _train(cfg, map_name, steps, core, _StampedSession)
    after = _replay_seconds(cfg, map_name, episodes, core)
    if timed.seeds != recorded.seeds:
        raise QdError("bench: the timed training run did not replay the recorded one")
    replayed = sum(len(actions) for _, actions in episodes)
    return rate, 2 * replayed / (before + after)


def _train(cfg: Config, map_name: str, steps: int, core: int, session_class):
    """(training steps/s, the session) of one seed of `qd train` on `map_name`."""
    from qdcli.run.loop.seed_loop import run_seed
    from qdcli.run.loop.tasks import SeedTask
    from qdcli.run.planning.plan import method_phases

    cfg = replace(cfg, checkpoint_every=10**9)
    phase = replace(method_phases(cfg, "train")[0], maps=(map_name,), steps=steps)
    sessions: list[_StampedSession] = []

    def factory(*args, **kwargs) -> _StampedSession:
        sessions.append(session_class.from_config(*args, **kwargs))
        return sessions[-1]

    # The loop's end: its last progress report, which follows the last episode's row
    # (the final one, done, follows writing the logs).
    reports: list[float] = []

    def progress(p) -> None:
        if not p.done:
            reports.append(time.perf_counter())

    with tempfile.TemporaryDirectory() as tmp:
        task = SeedTask(
            run_dir=Path(tmp),
            run="bench",
            method="train",
            seed=0,
            config=cfg,
            phases=(phase,),
            eval_every=0,
            eval_episodes=0,
            eval_epsilon=0.0,
            core=core,
        )
        run_seed(task, progress, session_factory=factory)
    (session,) = sessions
    return steps / (reports[-1] - session.t_first), session


def _replay_seconds(cfg: Config, map_name: str, episodes, core: int) -> float:
    """Seconds the bare engine (depth + labels, as the session) takes to replay episodes."""
    game = _bare_game(cfg, map_name, core)
    n = len(cfg.game.actions)
    onehot = [[i == a for i in range(n)] for a in range(n)]
    t0 = time.perf_counter()
    for seed, actions in episodes:
        game.set_seed(seed)
        game.new_episode()
        for a in actions:
            game.make_action(onehot[a], cfg.game.frameskip)
            game.get_state()
    dt = time.perf_counter() - t0
    game.close()
    return dt


def run_bench(
    cfg: Config, map_name: str = "deathmatch_practice", steps: int = 3000, core: int | None = None
) -> dict:
    core = sorted(os.sched_getaffinity(0))[0] if core is None else core
    before = os.sched_getaffinity(0)
    try:
        eng = bench_engine(cfg, map_name, steps, core)
        loop, us = bench_session(cfg, map_name, steps, core)
        train, replay = _train_and_replay(cfg, map_name, steps, core)
        stages = bench_stages(cfg, map_name, steps, core)
    finally:
        os.sched_setaffinity(0, before)
    return {
        "map": map_name,
        "steps": steps,
        "engine_steps_per_s": round(eng, 1),
        "loop_steps_per_s": round(loop, 1),
        "ratio": round(loop / eng, 3),
        "features_rewards_us": round(us, 2),
        "train_steps_per_s": round(train, 1),
        "engine_same_actions_steps_per_s": round(replay, 1),
        "train_ratio": round(train / replay, 3),
        # Median µs per training step by stage (bench_stages); "own" = all but the engine.
        **{f"stage_{name}_us": us for name, us in stages.items()},
        "stage_own_us": round(sum(us for name, us in stages.items() if name != "engine"), 2),
    }


# ------------------------------------------------------------------ worker scaling


def parse_workers(text: str) -> list[int]:
    """Parse "1,2,4" -> [1, 2, 4]; each at least 1 and at most the available cores."""
    try:
        counts = sorted({int(x) for x in text.split(",") if x.strip()})
    except ValueError:
        raise QdError(
            f"--workers: expected comma-separated counts such as 1,2, got {text!r}"
        ) from None
    cores = len(os.sched_getaffinity(0))
    if not counts or counts[0] < 1:
        raise QdError(f"--workers: counts must be >= 1, got {text!r}")
    if counts[-1] > cores:
        raise QdError(
            f"--workers: {counts[-1]} workers, but only {cores} cores are available "
            "(each worker needs its own core)"
        )
    return counts


def _scaling_worker(cfg: Config, map_name: str, steps: int, core: int, start, out) -> None:
    os.sched_setaffinity(0, {core})
    start.wait()  # every worker starts its loop (engine start included) together
    t0 = time.perf_counter()
    rate = bench_training(cfg, map_name, steps, core)
    out.put((core, rate, time.perf_counter() - t0))


def measure_workers(cfg: Config, map_name: str, steps: int, n: int) -> dict:
    """n pinned processes (cores 0..n-1 of the affinity), each running the training loop
    for `steps` steps from a common start. Aggregate steps/s = n x steps / the slowest
    worker's wall time (engine start included), so stragglers count against it."""
    ctx = mp.get_context("spawn")
    cores = sorted(os.sched_getaffinity(0))[:n]
    if len(cores) < n:  # the barrier would wait for workers that never start
        raise QdError(f"bench: {n} workers, but only {len(cores)} cores are available")
    start = ctx.Barrier(n)
    out = ctx.Queue()
    procs = [
        ctx.Process(target=_scaling_worker, args=(cfg, map_name, steps, c, start, out))
        for c in cores
    ]
    for p in procs:
        p.start()
    results = []
    try:
        for _ in procs:
            results.append(out.get(timeout=600))
    except queue.Empty:
        raise QdError(f"bench: a scaling worker did not finish ({n} workers)") from None
    finally:
        for p in procs:
            p.join(timeout=30)
    wall = max(r[2] for r in results)
    return {
        "workers": n,
        "steps_per_s": round(n * steps / wall, 1),
        "worker_steps_per_s": [round(r[1], 1) for r in sorted(results)],
    }


def run_scaling(cfg: Config, map_name: str, steps: int, counts: list[int]) -> list[dict]:
    """[{workers, steps_per_s, efficiency, worker_steps_per_s}] for each count (1 is
    always measured: efficiency = aggregate / (workers x the single worker's))."""
    rows = [measure_workers(cfg, map_name, steps, n) for n in sorted({1, *counts})]
    single = rows[0]["steps_per_s"]
    for row in rows:
        row["efficiency"] = round(row["steps_per_s"] / (row["workers"] * single), 3)
    return [r for r in rows if r["workers"] in counts]


# ------------------------------------------------------ evaluation off the critical path


def measure_eval_offload(cfg: Config, steps: int, eval_every: int, eval_episodes: int) -> dict:
    """Wall time of one eval-heavy seed (`qd train`, evaluation on validation every
    `eval_every` steps) with its evaluations inline, then on one spare worker
    (eval_pool.py); engine start-up included, since offloading starts a second engine."""
    from qdcli.run.loop.seed_loop import run_seed
    from qdcli.run.loop.tasks import SeedTask
    from qdcli.run.machine.cores import core_slot
    from qdcli.run.planning.plan import method_phases

    if len(os.sched_getaffinity(0)) < 2:
        raise QdError("bench: evaluation offloading needs 2 cores")
    cfg = replace(cfg, checkpoint_every=10**9)
    phase = replace(method_phases(cfg, "train")[0], steps=steps)
    walls = {}
    for label, spare in (("inline_s", 0), ("spare_workers_s", 1)):
        with tempfile.TemporaryDirectory() as tmp, core_slot() as core:
            task = SeedTask(
                Path(tmp), "bench", "train", 0, cfg, (phase,),
                eval_every, eval_episodes, 0.0, core=core, eval_workers=spare,
            )  # fmt: skip
            t0 = time.perf_counter()
            run_seed(task)
            walls[label] = round(time.perf_counter() - t0, 2)
    return {
        "steps": steps,
        "eval_every": eval_every,
        "eval_episodes": eval_episodes,
        **walls,
        "speedup": round(walls["inline_s"] / walls["spare_workers_s"], 3),
    }
