"""stable-baselines3 PPO or DQN on one map's Gymnasium environment, logged as qd logs.

One seed (`run_baseline_seed`): the agent trains on `--map` (qdcli.envs.DoomEnv: the
modules' binary features or the screen, the summed module reward) for exactly
`methods.train.steps` environment steps, the budget of `qd train`, with SB3's default
hyperparameters for the algorithm (MlpPolicy on features, CnnPolicy on pixels; DQN's
replay buffer capped at the run's steps). It is
evaluated as qd's agents are: before training, every `evaluation.every` steps and at
the end, `evaluation.episodes` episodes on `evaluation.map` with the same engine seeds
(episode_seed(seed, "eval", i)), greedy (deterministic=True) except for the config's
evaluation ε. Training episodes use qd's training engine seeds (episode_seed(seed,
"train", k)). Each episode's row has the episodes.parquet schema: the score by the map's
rule, the module rewards, pickups, kills and shots; `epsilon` is DQN's exploration
rate at the episode's start (NaN for PPO), `alpha` the learning rate, obey rates NaN (no
modules choose). An episode cut by the budget is logged with end_reason "budget".

Determinism: SB3's seed (Python, numpy and torch generators), one torch thread, the CPU
device and the engine seeds above make a seed's logs identical run to run. A seed is
finished when its evals.parquet exists (written last); an unfinished seed reruns from
the start on --resume (SB3 cannot continue a rollout bit-identically).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import gymnasium as gym
import numpy as np

from qdcli.agent.modules import StepEvents, explorer_module
from qdcli.config import Config
from qdcli.errors import QdError
from qdcli.run.folder.logs import EPISODES, EVALS, log_path, make_seed_dir, write_log
from qdcli.run.loop.episode import EpisodeTally
from qdcli.run.planning.plan import RunPlan

ALGOS = ("ppo", "dqn")
OBS_TYPES = ("features", "rgb")
METHOD = "baseline"  # the runs' method in run.toml and the logs
# A CPU torch first keeps pip from pulling a multi-GB CUDA build (README, "Baselines").
_INSTALL = "install a CPU torch, then pip install 'qdcli[baselines]'"


@dataclass(frozen=True)
class BaselineTask:
    """One seed of a baseline run."""

    run_dir: Path
    run: str  # the run's name (the logs' run column)
    seed: int
    config: Config  # the run's resolved config (budget and evaluation protocol)
    algo: str  # one of ALGOS
    obs_type: str  # one of OBS_TYPES
    map: str  # the training map


def agent_name(algo: str, obs_type: str) -> str:
    """What the run is, for tables and legends: e.g. "ppo-features", "dqn-rgb"."""
    return f"{algo}-{obs_type}"


def check_available() -> None:
    """Refuse with one line when the optional extra is not installed."""
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError as err:
        raise QdError(
            f"qd baseline needs stable-baselines3 and torch ({err}): {_INSTALL}"
        ) from None


def plan_baseline(
    cfg: Config, algo: str, obs_type: str, map_name: str, run_dir: Path, seeds: tuple[int, ...]
) -> RunPlan:
    """The run's seed tasks and its run.toml facts; checks the choices first."""
    if algo not in ALGOS:
        raise QdError(f"--algo: expected one of {', '.join(ALGOS)}, got {algo!r}")
    if obs_type not in OBS_TYPES:
        raise QdError(f"--obs: expected one of {', '.join(OBS_TYPES)}, got {obs_type!r}")
    if map_name not in cfg.maps:
        raise QdError(f"--map: unknown map {map_name!r} (configured: {', '.join(cfg.maps)})")
    if cfg.methods["train"].steps < 1:
        raise QdError("--steps: a baseline needs at least one learning step")
    tasks = tuple(
        BaselineTask(run_dir, run_dir.name, s, cfg, algo, obs_type, map_name) for s in seeds
    )
    meta = {
        "agent": agent_name(algo, obs_type),
        "algo": algo,
        "obs": obs_type,
        "map": map_name,
        "steps": cfg.methods["train"].steps,
        "baseline_versions": {p: _version(p) for p in ("stable-baselines3", "torch")},
    }
    return RunPlan(run_dir, METHOD, cfg, tasks, meta)  # type: ignore[arg-type]


def seed_done(task: BaselineTask) -> bool:
    return log_path(task.run_dir, task.seed, EVALS).is_file()


def run_baseline_seed(task: BaselineTask) -> None:
    """Train and evaluate one seed; writes its episodes and evals logs (evals last)."""
    if seed_done(task):
        return
    import torch
    from stable_baselines3 import DQN, PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    from qdcli.envs.doom_env import DoomEnv

    torch.set_num_threads(1)  # one core per seed, and torch's CPU reductions in one order
    cfg = task.config
    steps, every = cfg.methods["train"].steps, cfg.evaluation.every
    make_seed_dir(task.run_dir, task.seed)
    recorder = _EpisodeRecorder(DoomEnv(task.map, config=cfg, obs_type=task.obs_type), task)
    eval_env = DoomEnv(cfg.evaluation.map, config=cfg, obs_type=task.obs_type)
    try:
        algo = {"ppo": PPO, "dqn": DQN}[task.algo]
        policy = "MlpPolicy" if task.obs_type == "features" else "CnnPolicy"
        # SB3's defaults, but DQN's replay buffer holds at most the run's steps: the default
        # 1e6 would reserve 57 GB of 120x160 screens.
        extra = {"buffer_size": min(1_000_000, steps)} if task.algo == "dqn" else {}
        env = DummyVecEnv([lambda: recorder])
        model = algo(policy, env, seed=task.seed, device="cpu", verbose=0, **extra)
        recorder.model = model
        evals: list[dict] = []

        def evaluate(train_step: int) -> None:
            index = len({r["eval_index"] for r in evals})
            evals.extend(_evaluate(model, eval_env, task, index, train_step))

        class Budget(BaseCallback):
            """Evaluations every `every` steps; stops at exactly `steps` steps."""

            def _on_step(self) -> bool:
                n = self.num_timesteps
                if every > 0 and n % every == 0 and n < steps:
                    evaluate(n)
                return n < steps

        evaluate(0)
        model.learn(total_timesteps=steps, callback=Budget())
        recorder.cut_by_budget()
        if recorder.total_steps != steps:
            raise QdError(f"seed {task.seed}: trained {recorder.total_steps} steps, not {steps}")
        evaluate(steps)
    finally:
        recorder.close()
        eval_env.close()
    write_log(
        log_path(task.run_dir, task.seed, EPISODES),
        recorder.rows,
        EPISODES,
        task.config.module_names,
    )
    write_log(log_path(task.run_dir, task.seed, EVALS), evals, EVALS)


class _EpisodeRecorder(gym.Wrapper):
    """Wraps the training environment: one episodes row per training episode."""

    def __init__(self, env, task: BaselineTask) -> None:
        super().__init__(env)
        self.task = task
        self.map_cfg = task.config.maps[task.map]
        self.explorer = explorer_module(env.unwrapped.modules)
        self.model = None  # set once the model exists (epsilon, alpha columns)
        self.rows: list[dict] = []
        self.total_steps = 0
        self._open = False

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._begin()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.total_steps += 1
        self._tally.add(StepEvents(**info["events"]), self.explorer)
        self._rewards += info["reward_vector"]
        if terminated or truncated:
            self._end(info.get("end_reason") or "timeout")
        return obs, reward, terminated, truncated, info

    def cut_by_budget(self) -> None:
        """Log the episode in progress when the budget ran out (if it had a step)."""
        if self._open and self.total_steps > self._start:
            self._end("budget")

    def _begin(self) -> None:
        self._open = True
        self._start = self.total_steps
        self._t0 = time.perf_counter()
        self._tally = EpisodeTally()
        self._rewards = np.zeros(len(self.task.config.module_names))
        m = self.model
        self._epsilon = np.nan
        if m is not None and hasattr(m, "exploration_schedule"):  # DQN: its ε at this step
            warm = m.num_timesteps < m.learning_starts  # uniformly random actions until then
            remaining = m._current_progress_remaining
            self._epsilon = 1.0 if warm else float(m.exploration_schedule(remaining))
        lr = getattr(m, "learning_rate", np.nan) if m else np.nan
        self._alpha = float(lr) if isinstance(lr, int | float) else np.nan

    def _end(self, end_reason: str) -> None:
        self._open = False
        t = self._tally
        row = {
            "run": self.task.run,
            "method": METHOD,
            "seed": self.task.seed,
            "phase": METHOD,
            "episode": len(self.rows),
            "map": self.task.map,
            "step_start": self._start,
            "step_end": self.total_steps,
            "steps": self.total_steps - self._start,
            "score": t.score(
                self.map_cfg, (self.total_steps - self._start) * self.task.config.game.frameskip
            ),
            "reward": float(self._rewards.sum()),
            **t.log_columns(),
            "epsilon": self._epsilon,
            "alpha": self._alpha,
            "end_reason": end_reason,
            "wall_s": time.perf_counter() - self._t0,
        }
        for m, r in zip(self.task.config.module_names, self._rewards.tolist(), strict=True):
            row[f"reward_{m}"] = r
        self.rows.append(row)


def _evaluate(model, env, task: BaselineTask, eval_index: int, train_step: int) -> list[dict]:
    """`evaluation.episodes` frozen-policy episodes on `evaluation.map`: qd's eval rows."""
    cfg = task.config
    epsilon = cfg.evaluation.epsilon
    rng = np.random.default_rng([task.seed, 0, eval_index, 0xE7A1])  # as qd's evaluations
    explorer = explorer_module(env.modules)
    rows = []
    for i in range(cfg.evaluation.episodes):
        t0 = time.perf_counter()
        obs, info = env.reset(seed=task.seed, options={"stream": "eval", "episode": i})
        tally, steps = EpisodeTally(), 0
        while True:
            if epsilon > 0.0 and rng.random() < epsilon:
                action = int(rng.integers(env.action_space.n))
            else:
                action = int(model.predict(obs, deterministic=True)[0])
            obs, _, terminated, truncated, info = env.step(action)
            tally.add(StepEvents(**info["events"]), explorer)
            steps += 1
            if terminated or truncated:
                break
        rows.append(
            {
                "run": task.run,
                "method": METHOD,
                "seed": task.seed,
                "phase": METHOD,
                "eval_index": eval_index,
                "train_step": train_step,
                "eval_episode": i,
                "map": cfg.evaluation.map,
                "score": tally.score(cfg.maps[cfg.evaluation.map], steps * cfg.game.frameskip),
                "kills": tally.kills,
                "steps": steps,
                "end_reason": info.get("end_reason") or "timeout",
                "wall_s": time.perf_counter() - t0,
            }
        )
    return rows


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "missing"
