"""The modular agent: Q-decomposition (modular Sarsa(0)), thesis 3.4 Algorithm 3, and the
other arbitrators of the registry (qdcli.agent.arbitrators).

Each module j is a linear action-value function over its own binary sparse features:
Q_j(s, a) = w_j[a] · x_j(s), with w_j of shape (n_actions, n_features_j). A state's
features are given per module as an int array of the *active* indices (the 1s of
x_j(s)), so Q_j(s, a) = w_j[a, idx].sum() and the gradient of Q_j(s, a) is 1 on the
active indices of row a and 0 elsewhere.

The arbitrator picks a = argmax_a Σ_j Q_j(s, a), ε-greedy, ties uniformly at random.
Every module then learns with Sarsa on its own reward, bootstrapping on the action the
arbitrator actually takes next (on-policy, which removes the "illusion of control"):

    w_j[a, idx_s] += α (r_j + γ Q_j(s', a') − Q_j(s, a))      (target r_j at a terminal)

Dopamine-style, the runner owns the loop and the agent speaks three verbs:
`begin_episode(x) -> a`, `step(r, x', ...) -> a'`, `end_episode(r, ...)`; `act(x)`
chooses without touching any episode state (evaluation). A single-module agent
(pretraining) is the same class with one module.

The same class runs the other arbitrators of qdcli.agent.arbitrators (`arbitrator=`):
what they change is one choice in `_choose` (top_q) and one in the update (modular_q's
bootstrap, monolithic's shared TD error); the default path is Algorithm 3 as above. The
learned arbitrations (w_learning's W values, arbi_q's arbiter) add arbitration weights
per module (`arbitration_weights`), kept in the same flat buffer after the w_j, and
arbi_q's choice of module in s is part of the episode's state. Priorities
(`priorities=`, the config's agent.priorities) weigh the modules in the choice by a
function of the game variables, which the verbs then take (`variables=`).

Feature index arrays must hold unique, in-range, non-negative indices (binary features:
a duplicate would count twice in Q but be updated once).

Speed: a step's arithmetic (every module's Q values, the greedy candidates, the obey
counts and the TD update) runs in two compiled calls (qdcli.agent.kernels) on one flat
weight buffer, bit-identical to the numpy expressions above; `module_q` and `q` stay
plain numpy.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from qdcli.agent import arbitrators, kernels
from qdcli.config import AgentConfig, Priority
from qdcli.errors import QdError
from qdcli.observation import VARIABLE_INDEX, VARIABLES

Features = Sequence[np.ndarray]  # one int array of active indices per module


class KernelArrays(NamedTuple):
    """An agent as compiled code sees it (ModularAgent.kernel_arrays)."""

    rng: np.random.Generator
    w: np.ndarray  # every module's weights, flat (kernels.py's layout)
    layout: np.ndarray
    q: np.ndarray  # scratch: Q_j(s, ·) and their sum
    ties: np.ndarray  # scratch: greedy candidates
    returns: np.ndarray  # the episode's rewards summed per module
    counters: np.ndarray  # the episode's obey statistics
    lr: np.ndarray  # gamma, alpha, normalize
    step_flags: int  # kernels flags of a learning step
    end_flags: int  # ... of the terminal update
    choose_flags: int  # the arbitrator's acting rule
    n_actions: int
    arb: np.ndarray  # priority factors and the acting rule's values (kernels.py)
    picks: np.ndarray  # arbi_q's module in s and in s'
    prio_index: np.ndarray  # priority tables (kernels.priority_factors)
    prio_at: np.ndarray


def normalise_bias_index(index: int | None, n_features: int, where: str) -> int | None:
    """A bias column index in [0, n_features), accepting Python-style negatives."""
    if index is None:
        return None
    i = int(index)
    if i < 0:
        i += n_features
    if not 0 <= i < n_features:
        raise QdError(f"{where}: bias index {index} is outside 0..{n_features - 1}")
    return i


class ModularAgent:
    """Modular Sarsa(0) over binary sparse features; see the module docstring.

    module_names: one name per module, e.g. config.MODULE_NAMES, or one for pretraining.
    n_features: features per module (including its bias feature, if any).
    n_actions: size of the discrete action set (action index = button index).
    gamma: discount in [0, 1] (the thesis does not give it; the config does).
    init_weight: every weight starts here (thesis: 1.0).
    bias_index: per module, the column of its constant bias feature, or None. Only used
        to decide when a module "has signal" for the obey statistics.
    rng: the agent's own generator (ε draws and tie breaks); its state is checkpointed,
        so do not share it with other consumers.
    arbitrator: how modules combine (config.ARBITRATORS, see qdcli.agent.arbitrators).
    priorities: agent.priorities (config.Priority rows); those of modules the agent lacks
        are ignored (a pretraining phase's agent has one module). With any, the verbs
        need the state's game variables (`variables=`, observation.VARIABLES order).
    """

    def __init__(
        self,
        module_names: Sequence[str],
        n_features: Sequence[int],
        n_actions: int,
        *,
        gamma: float,
        init_weight: float = 1.0,
        bias_index: Sequence[int | None] | None = None,
        normalize_alpha: bool = False,
        rng: np.random.Generator,
        arbitrator: str = "q_decomposition",
        priorities: Sequence[Priority] = (),
    ) -> None:
        names = tuple(str(n) for n in module_names)
        sizes = tuple(int(n) for n in n_features)
        if not names:
            raise QdError("the agent needs at least one module")
        if len(set(names)) != len(names):
            raise QdError(f"module names must be unique, got {list(names)}")
        if len(sizes) != len(names):
            raise QdError(f"{len(names)} module names but {len(sizes)} feature counts")
        if any(n < 1 for n in sizes):
            raise QdError(f"every module needs at least one feature, got {list(sizes)}")
        if int(n_actions) < 1:
            raise QdError(f"n_actions must be at least 1, got {n_actions}")
        if not 0.0 <= gamma <= 1.0:
            raise QdError(f"gamma must be in [0, 1], got {gamma}")
        if bias_index is None:
            bias_index = [None] * len(names)
        if len(bias_index) != len(names):
            raise QdError(f"{len(names)} modules but {len(bias_index)} bias indices")

        self._names = names
        self._sizes = sizes
        self._n_actions = int(n_actions)
        self._gamma = float(gamma)
        self._init_weight = float(init_weight)
        self._bias = tuple(
            normalise_bias_index(b, n, f"module '{name}'")
            for b, n, name in zip(bias_index, sizes, names, strict=True)
        )
        self._rng = rng
        self._normalize = bool(normalize_alpha)
        self._rules = arbitrators.rules(arbitrator)
        # The arbitrator as kernel flags: its acting rule, its learning rule, and
        # whether per-module obey statistics are counted.
        self._choose_flags = kernels.TOP if self._rules.acts_by_top else 0
        self._learn_flags = kernels.LEARN
        if self._rules.bootstraps_on_own_greedy:
            self._learn_flags |= kernels.OWN_GREEDY
        if self._rules.joint_td:
            self._learn_flags |= kernels.JOINT
        self._record_flag = kernels.RECORD if self._rules.obey_rates else 0
        # The learned arbitrations: one bit each in the acting and learning flags (arbi_q's
        # also in the recording one: its choice of module moves on at every step).
        for learned, bit in ((self._rules.w_values, kernels.W_VALUES),
                             (self._rules.arbiter, kernels.ARBITER)):  # fmt: skip
            if learned:
                self._choose_flags |= bit
                self._learn_flags |= bit
        if self._rules.arbiter:
            self._record_flag |= kernels.ARBITER
        self._n_explore = len(names) if self._rules.arbiter else self._n_actions
        kernels.warm_up()
        # Every module's w_j back to back in one buffer (kernels.py's layout); self._w[j]
        # are views of it, so the weights are only ever written in place. The arbitration
        # weights (rows per module: 0, or 1 W row, or the arbiter's block) follow them.
        blocks = [self._n_actions * n for n in sizes]
        offsets = np.cumsum([0, *blocks[:-1]])
        rows = self._rules.arbitration_rows(len(names))
        extra = [rows * n for n in sizes]
        extra_offsets = sum(blocks) + np.cumsum([0, *extra[:-1]])
        self._w_flat = np.full(sum(blocks) + sum(extra), self._init_weight)
        self._w = [
            self._w_flat[o : o + b].reshape(self._n_actions, n)
            for o, b, n in zip(offsets, blocks, sizes, strict=True)
        ]
        self._extra = [
            self._w_flat[o : o + b].reshape(rows, n)
            for o, b, n in zip(extra_offsets, extra, sizes, strict=True)
        ] if rows else []  # fmt: skip
        for x in self._extra:
            x[...] = self._arbitration_init()
        bias_col = [-1 if b is None else b for b in self._bias]
        table = [offsets, sizes, bias_col, *([extra_offsets] if rows else [])]
        self._layout = np.array(table, np.int64)
        # Scratch of the kernels: Q_j(s, ·) per module plus their sum; greedy candidates
        # (actions, or arbi_q's modules); priority factors and the acting rule's values.
        self._q = np.zeros((len(names) + 1, self._n_actions))
        self._ties = np.zeros(max(self._n_actions, len(names)), np.int64)
        self._arb = np.ones((2, len(names)))
        self._arb[1] = 0.0
        # arbi_q's module in s (the episode's state, as the action) and in s' (scratch).
        self._picks = np.full(2, -1, np.int64)
        self._prio_index, self._prio_at = _priority_tables(priorities, names)
        if (self._prio_index[:, 0] >= 0).any():
            self._choose_flags |= kernels.PRIORITY
        self._lr = np.array([self._gamma, 0.0, float(self._normalize)])  # gamma, alpha, norm
        self._rewards_shape = (len(names),)
        # In-episode state: s (packed, kernels.pack: a copy, the caller may reuse its
        # buffers) and a, set by begin_episode/step.
        self._features: np.ndarray | None = None
        self._action: int | None = None
        # Obey statistics of the current episode: (steps with signal, of which obeyed).
        self._obey = np.zeros((2, len(names)), np.int64)
        # The current episode's rewards summed per module, in step order (the logs' rows).
        self._returns = np.zeros(len(names))

    @classmethod
    def from_config(
        cls,
        config: AgentConfig,
        module_names: Sequence[str],
        n_features: Sequence[int],
        n_actions: int,
        *,
        bias_index: Sequence[int | None] | None = None,
        rng: np.random.Generator,
    ) -> ModularAgent:
        """The agent with gamma and init_weight from the experiment's [agent] table."""
        return cls(
            module_names,
            n_features,
            n_actions,
            gamma=config.gamma,
            init_weight=config.init_weight,
            bias_index=bias_index,
            normalize_alpha=config.normalize_alpha,
            rng=rng,
            arbitrator=config.arbitrator,
            priorities=config.priorities,
        )

    # ----------------------------------------------------------------- properties

    @property
    def module_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def n_features(self) -> tuple[int, ...]:
        return self._sizes

    @property
    def n_actions(self) -> int:
        return self._n_actions

    @property
    def arbitrator(self) -> str:
        return self._rules.name

    @property
    def bias_index(self) -> tuple[int | None, ...]:
        return self._bias

    @property
    def weights(self) -> dict[str, np.ndarray]:
        """Copies of the weights, name -> float64 (n_actions, n_features_j)."""
        return {name: w.copy() for name, w in zip(self._names, self._w, strict=True)}

    @property
    def arbitration_rows(self) -> int:
        """Rows of each module's arbitration weights; 0: the arbitrator has none."""
        return self._extra[0].shape[0] if self._extra else 0

    @property
    def arbitration_weights(self) -> dict[str, np.ndarray]:
        """Copies of the arbitration weights (arbitrators.py: w_learning's W row u_j,
        arbi_q's arbiter block), name -> float64 (rows, n_features_j); {} for the others."""
        if not self._extra:
            return {}
        return {name: x.copy() for name, x in zip(self._names, self._extra, strict=True)}

    def set_arbitration_weights(self, name: str, weights: np.ndarray) -> None:
        """Replace one module's arbitration weights (shape as `arbitration_weights`)."""
        if not self._extra:
            raise QdError(f"arbitrator {self._rules.name!r} has no arbitration weights")
        j = self._module_index(name)
        self._extra[j][...] = self._finite(name, weights, self._extra[j].shape, "arbitration")

    def set_weights(self, name: str, weights: np.ndarray) -> None:
        """Replace one module's weights (e.g. from a pretrained agent, see
        `transfer_weights`). weights: (n_actions, n_features_j); copied as float64."""
        j = self._module_index(name)
        # in place: w_j is a view of the flat buffer
        self._w[j][...] = self._finite(name, weights, (self._n_actions, self._sizes[j]), "")

    def _module_index(self, name: str) -> int:
        if name not in self._names:
            raise QdError(f"unknown module '{name}'; the agent has {list(self._names)}")
        return self._names.index(name)

    @staticmethod
    def _finite(name: str, weights: np.ndarray, expected: tuple, kind: str) -> np.ndarray:
        what = f"{kind} weights" if kind else "weights"
        arr = np.asarray(weights)
        if arr.shape != expected:
            axes = "rows, features" if kind else "actions, features"
            raise QdError(
                f"{what} for module '{name}' have shape {arr.shape}, expected {expected} ({axes})"
            )
        if not np.all(np.isfinite(arr)):
            raise QdError(f"{what} for module '{name}' contain NaN or infinity")
        return arr

    # ------------------------------------------------------------------ Q values

    def module_q(self, features: Features) -> np.ndarray:
        """Per-module action values Q_j(s, ·): float64 (n_modules, n_actions)."""
        feats = self._checked(features)
        return np.stack(
            [w.take(f, axis=1).sum(axis=1) for w, f in zip(self._w, feats, strict=True)]
        )

    def q(self, features: Features) -> np.ndarray:
        """The combined action values Σ_j Q_j(s, ·): float64 (n_actions,) (unweighted by
        priorities)."""
        return self.module_q(features).sum(axis=0)

    # --------------------------------------------------------------------- verbs

    def begin_episode(
        self, features: Features, epsilon: float, *, variables: np.ndarray | None = None
    ) -> int:
        """Start an episode in state s (features per module); returns the first action.

        Resets the episode's obey statistics. Features are range-checked here (once per
        episode, so a wrong layout fails loudly) and copied: the caller may reuse buffers.
        variables: s's game variables (observation.VARIABLES order), needed with priorities.
        """
        self._obey[...] = 0
        self._returns[...] = 0.0
        s = kernels.pack(self._checked(features))
        action = self._choose(s, epsilon, self._rng, variables)
        kernels.record_and_learn(
            self._w_flat, self._layout, s, 0, s, action, self._q, self._arb, self._picks,
            self._q[0], self._obey, self._lr, self._record_flag,
        )  # fmt: skip
        self._features = s
        self._action = action
        return action

    def step(
        self,
        rewards: np.ndarray,
        features: Features,
        *,
        alpha: float,
        epsilon: float,
        learn: bool = True,
        variables: np.ndarray | None = None,
    ) -> int:
        """One non-terminal transition: the last action gave `rewards` and led to s'.

        rewards: (n_modules,) per-module rewards r_j for (s, a, s'), module order.
        features: s' per module. Chooses a' with the current weights first (Sarsa), then,
        if `learn`, updates every module with (s, a, r_j, s', a'); then s, a <- s', a'.
        Returns a'. With learn=False no weight is touched. variables: s''s game variables,
        needed with priorities.
        """
        if len(features) != len(self._names):
            self._copy(features)  # raises the layout error
        return self.step_packed(
            rewards, kernels.pack(features), alpha=alpha, epsilon=epsilon, learn=learn,
            variables=variables,
        )  # fmt: skip

    def step_packed(
        self,
        rewards: np.ndarray,
        features: np.ndarray,
        *,
        alpha: float,
        epsilon: float,
        learn: bool = True,
        variables: np.ndarray | None = None,
    ) -> int:
        """`step` with s' already packed (kernels.pack's format): one compiled call, two
        when greedy actions tie. The agent keeps the packed array as s: leave it
        unchanged until the next step."""
        if self._features is None:
            raise RuntimeError("step() before begin_episode()")
        r = np.asarray(rewards, dtype=np.float64)  # `_rewards` inline: a call per step less
        if r.shape != self._rewards_shape:
            self._rewards(rewards)  # raises
        if self._choose_flags & kernels.PRIORITY:
            self._priority_factors(variables)
        rng = self._rng
        # The ε draw before the kernel: Q values use no randomness, so the generator is
        # drawn in the same order as `_choose` draws it.
        explore = -1
        if epsilon > 0.0 and rng.random() < epsilon:
            explore = int(rng.integers(self._n_explore))
        self._lr[1] = alpha
        flags = self._record_flag | self._learn_flags if learn else self._record_flag
        w, layout, s, a, s2 = self._w_flat, self._layout, self._features, self._action, features
        arb, picks = self._arb, self._picks
        next_action = kernels.choose_and_learn(
            w, layout, s, a, s2, self._q, self._ties, arb, picks, r, self._returns, self._obey,
            self._lr, flags, self._choose_flags, explore,
        )  # fmt: skip
        if next_action < 0:
            if next_action == kernels.BAD_INDEX:
                self._checked(self._unpack(s2))  # raises the error naming the module
            next_action = self._settle(-next_action, rng)
            kernels.record_and_learn(
                w, layout, s, a, s2, next_action, self._q, arb, picks, r, self._obey, self._lr,
                flags,
            )  # fmt: skip
        self._features = s2
        self._action = next_action
        return next_action

    def end_episode(self, rewards: np.ndarray, *, alpha: float, learn: bool = True) -> None:
        """The last action gave `rewards` and ended the episode: target = r_j alone.

        rewards: (n_modules,). The obey statistics and returns stay readable until
        begin_episode.
        """
        if self._features is None:
            raise RuntimeError("end_episode() before begin_episode()")
        r = self._rewards(rewards)
        self._returns += r  # elementwise, as the kernel adds a step's rewards
        if learn:
            self._lr[1] = alpha
            kernels.record_and_learn(
                self._w_flat, self._layout, self._features, self._action, self._features, 0,
                self._q, self._arb, self._picks, r, self._obey, self._lr,
                self._learn_flags | kernels.TERMINAL,
            )  # fmt: skip
        self._features = None
        self._action = None

    def kernel_arrays(self) -> KernelArrays:
        """What a compiled step (compiled_step.py) reads and writes of this agent: its
        own arrays and generator, not copies."""
        return KernelArrays(
            self._rng, self._w_flat, self._layout, self._q, self._ties, self._returns,
            self._obey, self._lr, self._record_flag | self._learn_flags,
            self._learn_flags | kernels.TERMINAL, self._choose_flags, self._n_actions,
            self._arb, self._picks, self._prio_index, self._prio_at,
        )  # fmt: skip

    def continue_from(self, features: np.ndarray | None, action: int | None) -> None:
        """After compiled steps: the episode stands at s = features (packed, copied) and
        its action, or with None it has ended (as after end_episode). (arbi_q's module in
        s is in `kernel_arrays().picks`, which the compiled steps share.)"""
        self._features = None if features is None else features.copy()
        self._action = None if action is None else int(action)

    def act(
        self,
        features: Features,
        epsilon: float,
        *,
        rng: np.random.Generator | None = None,
        variables: np.ndarray | None = None,
    ) -> int:
        """Choose an action in s without learning and without touching episode state or
        obey statistics (frozen evaluation). rng: where ε draws and tie breaks come from;
        default the agent's own. Pass a separate evaluation generator so that how much
        is evaluated does not change the training trajectory. variables: s's game
        variables, needed with priorities."""
        if len(features) != len(self._names):
            self._copy(features)  # raises the layout error
        return self.act_packed(kernels.pack(features), epsilon, rng=rng, variables=variables)

    def act_packed(
        self,
        features: np.ndarray,
        epsilon: float,
        *,
        rng: np.random.Generator | None = None,
        variables: np.ndarray | None = None,
    ) -> int:
        """`act` with s already packed (kernels.pack's format, e.g. FeatureEncoder.encode)."""
        return self._choose(features, epsilon, self._rng if rng is None else rng, variables)

    def episode_obey_rates(self) -> dict[str, float]:
        """Per module: the fraction of this episode's action choices (begin_episode and
        step, exploratory ones included) at which the module had signal and the chosen
        action was one of its own greedy actions. A module has signal when it has an
        active feature other than its bias feature. NaN if it never had signal.

        q_decomposition, modular_q: how often the sum followed the module. top_q: how
        often the module won or agreed with the winner. monolithic: NaN (no module
        chooses; the columns stay so that every arbitrator's logs have one schema)."""
        return {
            name: (obeyed / signal if signal else float("nan"))
            for name, signal, obeyed in zip(self._names, *self._obey.tolist(), strict=True)
        }

    def episode_returns(self) -> list[float]:
        """Per module (module order): the rewards of this episode's steps and its ending,
        summed in step order."""
        return self._returns.tolist()

    def episode_obey_counts(self) -> dict[str, tuple[int, int]]:
        """Per module: (steps with signal, of which obeyed) this episode; for pooling."""
        return {
            name: (signal, obeyed)
            for name, signal, obeyed in zip(self._names, *self._obey.tolist(), strict=True)
        }

    # ---------------------------------------------------------------- checkpoint

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit-identically: weights, the rng state, the
        current (s, a) of an unfinished episode and its obey counters. Plain Python and
        numpy values (copies), picklable."""
        return {
            "module_names": list(self._names),
            "arbitrator": self._rules.name,
            "n_features": list(self._sizes),
            "n_actions": self._n_actions,
            "bias_index": list(self._bias),
            "weights": self.weights,
            "rng": copy.deepcopy(self._rng.bit_generator.state),
            "features": None if self._features is None else self._unpack(self._features),
            "action": self._action,
            "signal_steps": self._obey[0].tolist(),
            "obeyed_steps": self._obey[1].tolist(),
            # Only the learned arbitrations' (the others' states are as they always were):
            **({"arbitration": self.arbitration_weights} if self._extra else {}),
            **({"module": int(self._picks[0])} if self._rules.arbiter else {}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a `state_dict()`. The agent's layout (modules, features, actions) must
        match; gamma and init_weight come from the constructor (the config)."""
        try:
            layout = (
                tuple(state["module_names"]),
                tuple(int(n) for n in state["n_features"]),
                int(state["n_actions"]),
            )
            weights = state["weights"]
            rng_state = state["rng"]
            features = state["features"]
            action = state["action"]
            signal = [int(x) for x in state["signal_steps"]]
            obeyed = [int(x) for x in state["obeyed_steps"]]
            extra = state["arbitration"] if self._extra else {}
            module = int(state["module"]) if self._rules.arbiter else -1
        except (KeyError, TypeError, ValueError) as e:
            raise QdError(f"agent checkpoint is incomplete or corrupt ({e!r})") from None
        stored = state.get("arbitrator", "q_decomposition")
        if stored != self._rules.name:
            raise QdError(
                f"agent checkpoint was made by arbitrator {stored!r}; this agent's is "
                f"{self._rules.name!r}"
            )
        if layout != (self._names, self._sizes, self._n_actions):
            raise QdError(
                f"agent checkpoint has modules {list(layout[0])} with features "
                f"{list(layout[1])} and {layout[2]} actions; this agent has "
                f"{list(self._names)}, {list(self._sizes)}, {self._n_actions}"
            )
        kind = rng_state.get("bit_generator") if isinstance(rng_state, dict) else None
        if kind != type(self._rng.bit_generator).__name__:
            raise QdError(
                f"agent checkpoint rng is {kind}, "
                f"this agent's is {type(self._rng.bit_generator).__name__}"
            )
        if len(signal) != len(self._names) or len(obeyed) != len(self._names):
            raise QdError("agent checkpoint has obey counts for another number of modules")
        if action is not None and (
            isinstance(action, bool) or not isinstance(action, int) or
            not 0 <= action < self._n_actions
        ):  # fmt: skip
            raise QdError(f"agent checkpoint has action {action!r} of {self._n_actions}")
        if self._rules.arbiter and action is not None and not 0 <= module < len(self._names):
            raise QdError(f"agent checkpoint has module {module} of {len(self._names)}")
        try:
            for name in self._names:
                self.set_weights(name, weights[name])
                if self._extra:
                    self.set_arbitration_weights(name, extra[name])
            # numpy checks the state's keys and types, with TypeError/ValueError/KeyError
            self._rng.bit_generator.state = copy.deepcopy(rng_state)
            self._features = None if features is None else kernels.pack(self._checked(features))
        except (KeyError, TypeError, ValueError, OverflowError, IndexError) as e:
            raise QdError(f"agent checkpoint is corrupt ({type(e).__name__}: {e})") from None
        self._action = action
        self._picks[0] = module
        self._obey[...] = (signal, obeyed)

    # ------------------------------------------------------------------ internals

    def _choose(
        self,
        s: np.ndarray,
        epsilon: float,
        rng: np.random.Generator,
        variables: np.ndarray | None = None,
    ) -> int:
        """ε-greedy arbitration in s (packed); leaves Q_j(s, ·) in self._q (and arbi_q's
        module in self._picks[1]).

        Q values are exactly the numpy ones (take + sum per module), their total adds
        modules with features in module order, exact float ties (common: all weights
        start equal) are broken uniformly with one draw. arbi_q explores over modules and
        then takes the module's greedy action (a second draw if those tie).
        """
        flags = self._choose_flags
        if flags & kernels.PRIORITY:
            self._priority_factors(variables)
        k = kernels.q_values(self._w_flat, self._layout, s, self._q, self._ties, self._arb, flags)
        if k == kernels.BAD_INDEX:
            self._checked(self._unpack(s))  # raises the error naming the module
        if epsilon > 0.0 and rng.random() < epsilon:
            explored = int(rng.integers(self._n_explore))
            if not flags & kernels.ARBITER:
                return explored
            self._picks[1] = explored
            k = kernels.greedy_actions(self._q, explored, self._ties)
        elif flags & kernels.ARBITER:
            self._picks[1] = self._ties.item(0) if k == 1 else -1
            if k == 1:
                k = kernels.greedy_actions(self._q, self._picks.item(1), self._ties)
        return self._ties.item(0) if k == 1 else self._settle(k, rng)

    def _settle(self, k: int, rng: np.random.Generator) -> int:
        """kernels.settle in Python (a generator passed to compiled code costs ~10 us):
        one uniform draw among ties[:k], which for arbi_q without its module yet
        (picks[1] < 0) is the module, then its greedy action (a second draw if they tie)."""
        pick = self._ties.item(int(rng.integers(k)))
        if not self._choose_flags & kernels.ARBITER or self._picks.item(1) >= 0:
            return pick
        self._picks[1] = pick
        k = kernels.greedy_actions(self._q, pick, self._ties)
        return self._ties.item(0) if k == 1 else self._ties.item(int(rng.integers(k)))

    def _priority_factors(self, variables: np.ndarray | None) -> None:
        """The priority factors of the choice in a state with these game variables."""
        v = None if variables is None else np.asarray(variables, dtype=np.float64)
        if v is None or v.shape != (len(VARIABLES),):
            raise QdError(
                "agent.priorities weigh the modules by game variables: pass the state's "
                f"variables= ({len(VARIABLES)} values, {', '.join(VARIABLES)}), got "
                f"{'none' if v is None else v.shape}"
            )
        kernels.priority_factors(self._prio_index, self._prio_at, v, self._arb)

    def _arbitration_init(self) -> float:
        """Where the arbitration weights start: W at 0 (nobody has lost anything yet);
        the arbiter at init_weight, as the monolithic learner's Q of the same summed
        reward (qdcli.agent.arbitrators)."""
        return self._init_weight if self._rules.arbiter else 0.0

    def _unpack(self, s: np.ndarray) -> list[np.ndarray]:
        """kernels.pack's inverse: per-module intp index arrays."""
        m = len(self._names)
        ends = np.cumsum(s[:m]) + m
        return [
            s[e - n : e].astype(np.intp) for n, e in zip(s[:m].tolist(), ends.tolist(), strict=True)
        ]

    def _copy(self, features: Features) -> list[np.ndarray]:
        # Copy (and make intp, numpy's native index type): the caller may reuse buffers,
        # and s is read again at the next update.
        if len(features) != len(self._names):
            raise QdError(
                f"got features for {len(features)} modules, the agent has {len(self._names)}"
            )
        return [np.array(f, dtype=np.intp) for f in features]

    def _checked(self, features: Features) -> list[np.ndarray]:
        feats = self._copy(features)
        for f, n, name in zip(feats, self._sizes, self._names, strict=True):
            if f.ndim != 1:
                raise QdError(f"module '{name}': active indices must be 1-D, got {f.shape}")
            if f.size and (f.min() < 0 or f.max() >= n):
                raise QdError(f"module '{name}': active index out of 0..{n - 1}: {f.tolist()}")
            if np.unique(f).size != f.size:
                raise QdError(f"module '{name}': repeated active index in {f.tolist()}")
        return feats

    def _rewards(self, rewards: np.ndarray) -> np.ndarray:
        r = np.asarray(rewards, dtype=np.float64)
        if r.shape != self._rewards_shape:
            raise QdError(f"expected {len(self._names)} module rewards, got {rewards!r}")
        return r


def _priority_tables(
    priorities: Sequence[Priority], names: tuple[str, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """kernels.priority_factors' tables of the priorities of modules `names` (others are
    ignored): (M, 2) int64 [variable position or -1, breakpoints], (M, K, 2) float64."""
    mine = {p.module: p for p in priorities if p.module in names}
    width = max((len(p.at) for p in mine.values()), default=1)
    index = np.full((len(names), 2), -1, np.int64)
    at = np.zeros((len(names), width, 2))
    for j, name in enumerate(names):
        p = mine.get(name)
        if p is None:
            continue
        xs = [x for x, _ in p.at]
        if p.variable not in VARIABLE_INDEX:
            raise QdError(f"priority of module '{name}': unknown game variable {p.variable!r}")
        if not xs or any(b <= a for a, b in zip(xs, xs[1:], strict=False)):
            raise QdError(f"priority of module '{name}': breakpoints must increase, got {xs}")
        index[j] = (VARIABLE_INDEX[p.variable], len(p.at))
        at[j, : len(p.at)] = p.at
    return index, at
