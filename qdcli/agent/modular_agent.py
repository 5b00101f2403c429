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
bootstrap, monolithic's shared TD error); the default path is Algorithm 3 as above.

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
from qdcli.config import AgentConfig
from qdcli.errors import QdError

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
        kernels.warm_up()
        # Every module's w_j back to back in one buffer (kernels.py's layout); self._w[j]
        # are views of it, so the weights are only ever written in place.
        blocks = [self._n_actions * n for n in sizes]
        offsets = np.cumsum([0, *blocks[:-1]])
        self._w_flat = np.full(sum(blocks), self._init_weight)
        self._w = [
            self._w_flat[o : o + b].reshape(self._n_actions, n)
            for o, b, n in zip(offsets, blocks, sizes, strict=True)
        ]
        bias_col = [-1 if b is None else b for b in self._bias]
        self._layout = np.array([offsets, sizes, bias_col], np.int64)
        # Scratch of the kernels: Q_j(s, ·) per module plus their sum; greedy candidates.
        self._q = np.zeros((len(names) + 1, self._n_actions))
        self._ties = np.zeros(self._n_actions, np.int64)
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

    def set_weights(self, name: str, weights: np.ndarray) -> None:
        """Replace one module's weights (e.g. from a pretrained agent, see
        `transfer_weights`). weights: (n_actions, n_features_j); copied as float64."""
        if name not in self._names:
            raise QdError(f"unknown module '{name}'; the agent has {list(self._names)}")
        j = self._names.index(name)
        arr = np.asarray(weights)
        expected = (self._n_actions, self._sizes[j])
        if arr.shape != expected:
            raise QdError(
                f"weights for module '{name}' have shape {arr.shape}, expected {expected} "
                "(actions, features)"
            )
        if not np.all(np.isfinite(arr)):
            raise QdError(f"weights for module '{name}' contain NaN or infinity")
        self._w[j][...] = arr  # in place: w_j is a view of the flat buffer

    # ------------------------------------------------------------------ Q values

    def module_q(self, features: Features) -> np.ndarray:
        """Per-module action values Q_j(s, ·): float64 (n_modules, n_actions)."""
        feats = self._checked(features)
        return np.stack(
            [w.take(f, axis=1).sum(axis=1) for w, f in zip(self._w, feats, strict=True)]
        )

    def q(self, features: Features) -> np.ndarray:
        """The arbitrator's combined action values Σ_j Q_j(s, ·): float64 (n_actions,)."""
        return self.module_q(features).sum(axis=0)

    # --------------------------------------------------------------------- verbs

    def begin_episode(self, features: Features, epsilon: float) -> int:
        """Start an episode in state s (features per module); returns the first action.

        Resets the episode's obey statistics. Features are range-checked here (once per
        episode, so a wrong layout fails loudly) and copied: the caller may reuse buffers.
        """
        self._obey[...] = 0
        self._returns[...] = 0.0
        s = kernels.pack(self._checked(features))
        action = self._choose(s, epsilon, self._rng)
        kernels.record_and_learn(
            self._w_flat, self._layout, s, 0, s, action, self._q, self._q[0], self._obey,
            self._lr, self._record_flag,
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
    ) -> int:
        """One non-terminal transition: the last action gave `rewards` and led to s'.

        rewards: (n_modules,) per-module rewards r_j for (s, a, s'), module order.
        features: s' per module. Chooses a' with the current weights first (Sarsa), then,
        if `learn`, updates every module with (s, a, r_j, s', a'); then s, a <- s', a'.
        Returns a'. With learn=False no weight is touched.
        """
        if len(features) != len(self._names):
            self._copy(features)  # raises the layout error
        return self.step_packed(
            rewards, kernels.pack(features), alpha=alpha, epsilon=epsilon, learn=learn
        )

    def step_packed(
        self,
        rewards: np.ndarray,
        features: np.ndarray,
        *,
        alpha: float,
        epsilon: float,
        learn: bool = True,
    ) -> int:
        """`step` with s' already packed (kernels.pack's format): one compiled call, two
        when greedy actions tie. The agent keeps the packed array as s: leave it
        unchanged until the next step."""
        if self._features is None:
            raise RuntimeError("step() before begin_episode()")
        r = np.asarray(rewards, dtype=np.float64)  # `_rewards` inline: a call per step less
        if r.shape != self._rewards_shape:
            self._rewards(rewards)  # raises
        rng = self._rng
        # The ε draw before the kernel: Q values use no randomness, so the generator is
        # drawn in the same order as `_choose` draws it.
        explore = -1
        if epsilon > 0.0 and rng.random() < epsilon:
            explore = int(rng.integers(self._n_actions))
        self._lr[1] = alpha
        flags = self._record_flag | self._learn_flags if learn else self._record_flag
        w, layout, s, a, s2 = self._w_flat, self._layout, self._features, self._action, features
        next_action = kernels.choose_and_learn(
            w, layout, s, a, s2, self._q, self._ties, r, self._returns, self._obey, self._lr,
            flags, self._choose_flags, explore,
        )  # fmt: skip
        if next_action < 0:
            if next_action == kernels.BAD_INDEX:
                self._checked(self._unpack(s2))  # raises the error naming the module
            next_action = self._ties.item(int(rng.integers(-next_action)))
            kernels.record_and_learn(
                w, layout, s, a, s2, next_action, self._q, r, self._obey, self._lr, flags
            )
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
                self._q, r, self._obey, self._lr, self._learn_flags | kernels.TERMINAL,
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
        )  # fmt: skip

    def continue_from(self, features: np.ndarray | None, action: int | None) -> None:
        """After compiled steps: the episode stands at s = features (packed, copied) and
        its action, or with None it has ended (as after end_episode)."""
        self._features = None if features is None else features.copy()
        self._action = None if action is None else int(action)

    def act(
        self, features: Features, epsilon: float, *, rng: np.random.Generator | None = None
    ) -> int:
        """Choose an action in s without learning and without touching episode state or
        obey statistics (frozen evaluation). rng: where ε draws and tie breaks come from;
        default the agent's own. Pass a separate evaluation generator so that how much
        is evaluated does not change the training trajectory."""
        if len(features) != len(self._names):
            self._copy(features)  # raises the layout error
        return self.act_packed(kernels.pack(features), epsilon, rng=rng)

    def act_packed(
        self, features: np.ndarray, epsilon: float, *, rng: np.random.Generator | None = None
    ) -> int:
        """`act` with s already packed (kernels.pack's format, e.g. FeatureEncoder.encode)."""
        return self._choose(features, epsilon, self._rng if rng is None else rng)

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
        try:
            for name in self._names:
                self.set_weights(name, weights[name])
            # numpy checks the state's keys and types, with TypeError/ValueError/KeyError
            self._rng.bit_generator.state = copy.deepcopy(rng_state)
            self._features = None if features is None else kernels.pack(self._checked(features))
        except (KeyError, TypeError, ValueError, OverflowError, IndexError) as e:
            raise QdError(f"agent checkpoint is corrupt ({type(e).__name__}: {e})") from None
        self._action = action
        self._obey[...] = (signal, obeyed)

    # ------------------------------------------------------------------ internals

    def _choose(self, s: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
        """ε-greedy arbitration in s (packed); leaves Q_j(s, ·) in self._q.

        Q values are exactly the numpy ones (take + sum per module), their total adds
        modules with features in module order, exact float ties (common: all weights
        start equal) are broken uniformly with one draw.
        """
        k = kernels.q_values(self._w_flat, self._layout, s, self._q, self._ties, self._choose_flags)
        if k == kernels.BAD_INDEX:
            self._checked(self._unpack(s))  # raises the error naming the module
        if epsilon > 0.0 and rng.random() < epsilon:
            return int(rng.integers(self._n_actions))
        return self._ties.item(0) if k == 1 else self._ties.item(int(rng.integers(k)))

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
