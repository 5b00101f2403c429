"""One seed's run: phases of training with periodic frozen evaluation, logs, checkpoints.

The loop is the thesis's Algorithm 3 with the Dopamine split: the runner owns the
episode loop, evaluation, checkpoints and logs; the agent only chooses and learns.

Determinism: every random draw comes from (a) the agent's own generator, seeded from
the run seed and checkpointed, (b) per-evaluation generators derived from (seed,
evaluation index), and (c) engine seeds derived from (seed, stream, episode index).
Resuming from a checkpoint therefore replays exactly what an uninterrupted run does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from qdcli.agent import schedules
from qdcli.agent.build import build_agent, combined_agent, write_final_weights
from qdcli.agent.compiled_step import END
from qdcli.agent.modular_agent import ModularAgent
from qdcli.agent.modules import FeatureEncoder, Module, build_modules, features_of
from qdcli.errors import EngineCrash, QdError
from qdcli.observation import variables_of
from qdcli.run.folder.checkpoint import (
    Checkpoint,
    checkpoint_path,
    load_checkpoint,
    save_checkpoint,
)
from qdcli.run.folder.event_log import append_event
from qdcli.run.folder.live_curves import LiveCurves
from qdcli.run.folder.logs import (
    EPISODES,
    EVALS,
    log_path,
    make_seed_dir,
    read_log,
    seed_dir,
    write_log,
)
from qdcli.run.loop.compiled_steps import CompiledSteps, engine_step
from qdcli.run.loop.episode import EpisodeTally
from qdcli.run.loop.eval_pool import EvalPool, evaluate_point
from qdcli.run.loop.evaluation import SessionFactory, run_evaluation
from qdcli.run.loop.progress import Progress, ProgressFn
from qdcli.run.loop.resume_check import check_checkpoint
from qdcli.run.loop.tasks import (
    EvalTask,
    Phase,
    SeedTask,
    eval_episodes_total,
    evals_due,
    map_for_episode,
    total_steps,
)
from qdcli.world.session import GameSession, episode_seed

MAX_ENGINE_RESTARTS = 3


@dataclass
class _SeedState:
    """The resumable state of one seed (what the checkpoint holds)."""

    phase_index: int = 0
    phase_step: int = 0
    total_step: int = 0
    episode: int = 0  # training episodes done, all phases
    eval_index: int = 0  # evaluations done in the current phase
    agent: dict | None = None  # ModularAgent.state_dict() of the current phase
    finished: dict[str, np.ndarray] = field(default_factory=dict)  # module -> weights
    # module -> arbitration weights (w_learning, arbi_q) of the last phase that learned any
    arbitration: dict[str, np.ndarray] = field(default_factory=dict)
    episode_rows: list[dict] = field(default_factory=list)
    eval_rows: list[dict] = field(default_factory=list)
    done: bool = False


# What the checkpoint holds of the state (the logs' rows are held as their counts).
_IN_CHECKPOINT = tuple(
    f.name for f in fields(Checkpoint) if f.name in {g.name for g in fields(_SeedState)}
)


class _Seed:
    """Runs one SeedTask; sessions and modules live here, state in `_SeedState`."""

    def __init__(
        self, task: SeedTask, progress: ProgressFn | None, session_factory: SessionFactory
    ) -> None:
        self.task = task
        self.session_factory = session_factory
        self.cfg = task.config
        self.progress = progress or (lambda p: None)
        self.dir = seed_dir(task.run_dir, task.seed)
        self.ckpt_path = checkpoint_path(self.dir)
        self.sessions: dict[str, GameSession] = {}
        self.total = total_steps(task)
        self.eval_total = eval_episodes_total(task)
        self.restarts = 0
        # Spare workers: evaluations run there while training goes on (eval_pool.py).
        self.evals: EvalPool | None = None
        self.phase: Phase | None = None  # the phase running (progress of late evaluations)
        self.rates: schedules.RateTable | None = None  # its α and ε by step
        self.curves: LiveCurves | None = None  # TensorBoard scalars while it runs
        self._truncates = self.cfg.agent.bootstrap_on_timeout

    # -- sessions ----------------------------------------------------------------------

    def session(self, map_name: str) -> GameSession:
        if map_name not in self.sessions:
            self.sessions[map_name] = self.session_factory(
                self.cfg, self.cfg.maps[map_name], core=self.task.core
            )
        return self.sessions[map_name]

    def close(self) -> None:
        for s in self.sessions.values():
            s.close()
        self.sessions.clear()

    # -- state -------------------------------------------------------------------------

    def _read_rows(self, table: str) -> list[dict]:
        path = log_path(self.task.run_dir, self.task.seed, table)
        return read_log(path, table) if path.exists() else []

    def load_state(self) -> _SeedState:
        ckpt = load_checkpoint(self.ckpt_path)
        if ckpt is None:
            return _SeedState()
        check_checkpoint(ckpt, self.task, self.ckpt_path)
        st = _SeedState(**{name: getattr(ckpt, name) for name in _IN_CHECKPOINT})
        # Logs may hold rows written after the checkpoint (a crash in between): the
        # checkpoint's counts say which rows are part of the consistent state.
        n_ep, n_ev = ckpt.n_episode_rows, ckpt.n_eval_rows
        st.episode_rows = self._read_rows(EPISODES)[:n_ep]
        st.eval_rows = self._read_rows(EVALS)[:n_ev]
        if len(st.episode_rows) != n_ep or len(st.eval_rows) != n_ev:
            raise QdError(
                f"{self.dir}: logs are shorter than the checkpoint says; "
                "the seed cannot be resumed (delete the seed folder to rerun it)"
            )
        return st

    def save_state(self, st: _SeedState, agent: ModularAgent | None) -> None:
        self._collect_evals(st, wait=True)  # a checkpoint never names a running evaluation
        write_log(
            log_path(self.task.run_dir, self.task.seed, EPISODES),
            st.episode_rows,
            EPISODES,
            self.cfg.module_names,
        )
        write_log(log_path(self.task.run_dir, self.task.seed, EVALS), st.eval_rows, EVALS)
        ckpt = Checkpoint(
            **{name: getattr(st, name) for name in _IN_CHECKPOINT if name != "agent"},
            agent=agent.state_dict() if agent is not None else None,
            n_episode_rows=len(st.episode_rows),
            n_eval_rows=len(st.eval_rows),
        )
        save_checkpoint(self.ckpt_path, ckpt)

    # -- the run -----------------------------------------------------------------------

    def run(self) -> None:
        make_seed_dir(self.task.run_dir, self.task.seed)
        if self.task.eval_workers and self.task.eval_episodes > 0:
            self.evals = EvalPool(self.task.eval_workers)
            append_event(self.dir, f"evaluations on {self.task.eval_workers} spare worker(s)")
        try:
            self._run_restarting()
        finally:
            if self.evals is not None:
                self.evals.close()

    def _run_restarting(self) -> None:
        while True:
            try:
                self._run_from_checkpoint()
                return
            except EngineCrash as err:
                self.close()
                if self.evals is not None:
                    self.evals.discard()
                self.restarts += 1
                append_event(
                    self.dir,
                    f"engine crash ({err}); restart {self.restarts} from the last checkpoint",
                )
                if self.restarts > MAX_ENGINE_RESTARTS:
                    raise QdError(
                        f"seed {self.task.seed}: engine crashed "
                        f"{self.restarts} times, giving up ({err})"
                    ) from None
            finally:
                self.close()

    def _run_from_checkpoint(self) -> None:
        st = self.load_state()
        if st.done:
            self._report(st, done=True)
            return
        phases = self.task.phases  # every phase done, not written done: weights are next
        self._report(st, phase=phases[min(st.phase_index, len(phases) - 1)], note="starting")
        offsets, at = {}, 0
        for p in self.task.phases:
            offsets[p.name], at = at, at + p.steps
        self.curves = LiveCurves(self.dir, offsets, resume_step=st.total_step)
        try:
            self._run_phases(st)
        finally:
            self.curves.close()
            self.curves = None

    def _run_phases(self, st: _SeedState) -> None:
        while st.phase_index < len(self.task.phases):
            phase = self.task.phases[st.phase_index]
            modules = build_modules(self.cfg.modules, phase.modules, self.cfg.game.fov, phase.bias)
            agent = self._agent(phase, modules, st)
            self._train_phase(phase, modules, agent, st)
            for name in phase.modules:
                st.finished[name] = agent.weights[name]  # already a copy
            if agent.arbitration_rows:
                st.arbitration = agent.arbitration_weights  # copies
            st.phase_index += 1
            st.phase_step = 0
            st.eval_index = 0
            self.save_state(st, None)
        self._write_weights(st)
        st.done = True
        self.save_state(st, None)
        self._report(st, done=True)

    def _agent(self, phase: Phase, modules: list[Module], st: _SeedState) -> ModularAgent:
        """The phase's agent: from the checkpoint when resuming mid-phase, else fresh
        (from the phase's initial weights, if any)."""
        rng = np.random.default_rng([self.task.seed, st.phase_index, 0xA6E])
        if st.agent is not None:
            agent = build_agent(self.cfg, modules, rng)
            try:
                agent.load_state_dict(st.agent)
            except QdError as err:
                raise QdError(f"{self.ckpt_path}: {err}") from None
            return agent
        return build_agent(self.cfg, modules, rng, init_weights=phase.init_weights)

    def _train_phase(
        self, phase: Phase, modules: list[Module], agent: ModularAgent, st: _SeedState
    ) -> None:
        every = self.task.eval_every
        ckpt_every = max(1, self.cfg.checkpoint_every)
        self.phase = phase
        self.rates = schedules.RateTable(phase.alpha, phase.epsilon)
        # Inline, a checkpoint follows each evaluation so that a resume does not redo
        # it; offloaded, that checkpoint would wait for it, so only the cadence counts.
        save_after_eval = self.evals is None
        if st.phase_step == 0 and st.eval_index == 0:
            self._evaluate(phase, agent, st)
            if save_after_eval:
                self.save_state(st, agent)
        next_ckpt = (st.phase_step // ckpt_every + 1) * ckpt_every
        episode_in_phase = sum(1 for r in st.episode_rows if r["phase"] == phase.name)
        encoder = FeatureEncoder(modules)
        compiled: dict[str, CompiledSteps] = {}  # per map: this phase's compiled steps
        while st.phase_step < phase.steps:
            map_name = map_for_episode(phase, episode_in_phase)
            if map_name not in compiled:  # before the episode starts: it compiles or loads
                compiled[map_name] = CompiledSteps(self.session(map_name), modules, agent, encoder)
            evaluated = self._train_episode(phase, modules, compiled[map_name], agent, st, every)
            episode_in_phase += 1
            self._collect_evals(st)
            if st.phase_step >= next_ckpt or (evaluated and save_after_eval):
                self.save_state(st, agent)
                next_ckpt = (st.phase_step // ckpt_every + 1) * ckpt_every
        # A final evaluation at the end of the phase, unless one just ran there.
        if evals_due(phase.steps, st.phase_step, every) > st.eval_index:
            self._evaluate(phase, agent, st)

    def _train_episode(
        self,
        phase: Phase,
        modules: list[Module],
        steps: CompiledSteps,
        agent: ModularAgent,
        st: _SeedState,
        every: int,
    ) -> bool:
        """Play one training episode (cut short at the phase's step budget). Returns
        whether an evaluation ran during it."""
        t0 = time.perf_counter()
        session = steps.session
        map_cfg = session.map
        obs = session.new_episode(episode_seed(self.task.seed, "train", st.episode))
        for m in modules:
            m.reset(obs)
        step_start = st.phase_step
        alpha0 = schedules.value(phase.alpha, st.phase_step)
        eps0 = schedules.value(phase.epsilon, st.phase_step)
        a = agent.begin_episode(features_of(modules, obs), eps0, variables=variables_of(obs))
        steps.start(obs, a)
        # The per-step loop: local names, one compiled call a step, and one look up from
        # the engine at the steps where something else is due (right after the engine's
        # step every Python call is a cold one; docs/engine.md, Speed).
        evaluated = False
        end_reason = "budget"
        phase_steps = phase.steps
        rates, first, last = self.rates, 0, 0  # window: alphas[s - first] = α at step s < last
        step_state, step, arrays = session.step_state, engine_step, steps.arrays
        phase_step, offset = st.phase_step, st.total_step - st.phase_step
        stop = _next_stop(phase_step, offset, every, phase_steps)
        truncating = self._truncates and session.map.timeout > 0
        truncate_at = step_start + _steps_before_timeout(session) if truncating else None
        while True:
            state = step_state(a)
            phase_step += 1
            if phase_step >= last:  # α at phase_step - 1, ε at phase_step
                first, alphas, epsilons = rates.window(phase_step - 1)
                last = first + len(alphas) - 1
            if state is None:  # the engine's episode is over
                obs2 = session.observe()
                steps.end(obs2, alphas[phase_step - 1 - first])
                end_reason, a = obs2.end_reason or "timeout", END
            else:
                alpha, epsilon = alphas[phase_step - 1 - first], epsilons[phase_step - first]
                a = step(arrays, *state, alpha, epsilon)
                if a < 0:
                    steps.check(a)  # raises unless END: out of shells
                    end_reason = "no_ammo"
                elif phase_step == truncate_at:  # bootstrapped above; the timeout is next
                    end_reason, a = "timeout", TRUNCATED
            if a < 0 or phase_step >= stop:
                st.phase_step, st.total_step = phase_step, phase_step + offset
                if every > 0 and phase_step % every == 0 and phase_step < phase_steps:
                    self._evaluate(phase, agent, st)
                    evaluated = True
                if a < 0 or phase_step >= phase_steps:
                    break  # a budget cut mid-episode is logged with end_reason "budget"
                if st.total_step % 500 == 0:
                    self._report(st, phase=phase)
                stop = _next_stop(phase_step, offset, every, phase_steps)
        steps.close(ended=a in (END, TRUNCATED))
        tally = EpisodeTally.of(steps.tally())
        returns = agent.episode_returns()
        row = {
            "run": self.task.run,
            "method": self.task.method,
            "seed": self.task.seed,
            "phase": phase.name,
            "episode": st.episode,
            "map": map_cfg.name,
            "step_start": step_start,
            "step_end": st.phase_step,
            "steps": st.phase_step - step_start,
            "score": tally.score(map_cfg, (st.phase_step - step_start) * session.frameskip),
            "reward": float(np.sum(returns)),
            **tally.log_columns(),
            "epsilon": eps0,
            "alpha": alpha0,
            "end_reason": end_reason,
            "wall_s": time.perf_counter() - t0,
        }
        for j, m in enumerate(modules):
            row[f"reward_{m.name}"] = returns[j]
        for name, rate in agent.episode_obey_rates().items():
            row[f"obey_{name}"] = rate
        st.episode_rows.append(row)
        if self.curves is not None:
            self.curves.episode(row)
        st.episode += 1
        self._report(st, phase=phase, last_score=row["score"])
        return evaluated

    def _evaluate(self, phase: Phase, agent: ModularAgent, st: _SeedState) -> None:
        """Frozen weights, `eval_episodes` episodes on the phase's evaluation map
        (`evaluate_point`): here, or on a spare worker while training goes on."""
        modules, player = self._evaluated_agent(phase, agent)
        point = (self.task, phase, st.phase_index, st.eval_index, st.phase_step)
        st.eval_index += 1
        if self.evals is not None:
            self.evals.submit(*point, modules, player)
            return
        n = self.task.eval_episodes
        self._report(st, phase=phase, note=f"eval 0/{n}")  # shown while it plays

        def report(i: int, result: dict) -> None:
            if i + 1 < n:
                self._report(st, phase=phase, note=f"eval {i + 1}/{n}", eval_playing=i + 1)

        rows = evaluate_point(*point, modules, player, self.session, on_episode=report)
        self._add_eval_rows(st, rows)
        self._report(st, phase=phase, last_eval=_mean_score(rows))

    def _collect_evals(self, st: _SeedState, *, wait: bool = False) -> None:
        """Offloaded evaluations finished so far (all with wait), in submission order."""
        if self.evals is None:
            return
        for rows in self.evals.collect(wait=wait):
            self._add_eval_rows(st, rows)
            self._report(st, phase=self.phase, last_eval=_mean_score(rows))

    def _add_eval_rows(self, st: _SeedState, rows: list[dict]) -> None:
        st.eval_rows += rows
        if self.curves is not None:
            self.curves.evaluation(rows)

    def _evaluated_agent(
        self, phase: Phase, agent: ModularAgent
    ) -> tuple[list[Module], ModularAgent]:
        """The agent an evaluation plays: the training agent itself, or for a phase with
        frozen modules the combined agent (agent/build.py)."""
        fov = self.cfg.game.fov
        if not phase.frozen:
            return build_modules(self.cfg.modules, phase.modules, fov, phase.bias), agent
        assert phase.init_weights is not None
        bias = phase.bias if phase.eval_bias is None else phase.eval_bias
        return combined_agent(
            self.cfg, agent, phase.modules, phase.bias, phase.frozen, phase.init_weights, bias,
            self.task.seed,
        )  # fmt: skip

    def _write_weights(self, st: _SeedState) -> None:
        """weights.npz: every trained module's final weights, and the frozen modules'
        exactly as their init file holds them (so the file is the evaluated agent)."""
        bias: dict[str, bool] = {}
        frozen_from: dict = {}
        for p in self.task.phases:  # the first phase that names a module
            for name in p.modules:
                bias.setdefault(name, p.bias)
            for name in p.frozen:
                frozen_from.setdefault(name, p.init_weights)
        joint = any(len(p.modules) > 1 for p in self.task.phases)
        write_final_weights(
            self.dir / "weights.npz", self.cfg, st.finished, bias, frozen_from, joint_run=joint,
            arbitration=st.arbitration,
        )  # fmt: skip

    def _report(
        self,
        st: _SeedState,
        *,
        phase: Phase | None = None,
        done: bool = False,
        last_score: float | None = None,
        last_eval: float | None = None,
        note: str = "",
        eval_playing: int = 0,
    ) -> None:
        """eval_playing: episodes of the evaluation in progress already played."""
        self.progress(
            Progress(
                seed=self.task.seed,
                phase=phase.name if phase else "",
                step=sum(p.steps for p in self.task.phases[: st.phase_index]) + st.phase_step
                if not done
                else self.total,
                total=self.total,
                episodes=st.episode,
                last_score=last_score,
                last_eval=last_eval,
                done=done,
                note=note,
                eval_done=self.eval_total if done else len(st.eval_rows) + eval_playing,
                eval_total=self.eval_total,
            )
        )


def run_seed(
    task: SeedTask | EvalTask,
    progress: ProgressFn | None = None,
    *,
    session_factory: SessionFactory = GameSession.from_config,
) -> None:
    """Run (or resume) one seed to completion. Raises QdError on unrecoverable input.

    session_factory: what opens a map (`GameSession.from_config`'s signature); `qd
    bench` passes one that also records the actions and the time spent in the engine.
    """
    if isinstance(task, EvalTask):
        run_evaluation(task, progress, session_factory=session_factory)
    else:
        _Seed(task, progress, session_factory).run()


TRUNCATED = END - 1  # the loop's own end of an episode: one step before the timeout


def _steps_before_timeout(session: GameSession) -> int:
    """The learning steps of an episode that the map's timeout ends, less one: the engine
    ends the episode at `timeout` tics after its start (docs/engine.md), so the step
    that reaches it has no next state, and a truncating episode stops just before it."""
    return -(-session.map.timeout // session.frameskip) - 1


def _next_stop(phase_step: int, offset: int, every: int, phase_steps: int) -> int:
    """The next phase step after `phase_step` at which the training loop has something
    to do besides stepping: an evaluation (every `every`), the phase's end, or a progress
    report (every 500 total steps; total = phase step + offset)."""
    stop = min(phase_steps, phase_step + 500 - (phase_step + offset) % 500)
    return min(stop, (phase_step // every + 1) * every) if every > 0 else stop


def _mean_score(rows: list[dict]) -> float | None:
    return float(np.mean([r["score"] for r in rows])) if rows else None
