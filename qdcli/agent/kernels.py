"""Compiled per-step kernels of the agent: Q values, the greedy choice, the TD update.

Why compiled: a learning step is ~5 tiny modules x ~6 actions; as numpy calls it is
call overhead (take, sum, tolist per module), ~10 us of a ~30 us budget. One kernel
call does all modules at once (numba: see qdcli/compiled.py).

Layouts (all int64 / float64, C order):
- weights: every module's w_j (n_actions, n_j) back to back in one flat float64 buffer;
  `layout` (3, M) holds per module its offset there, n_j, and its bias column (-1: none).
- features: one int64 array, the M per-module active counts first, then the indices of
  module 0, module 1, ... (see `pack`).
- arbitration weights (w_learning, arbi_q; qdcli.agent.arbitrators): per module j a
  (R, n_j) block over its own features after all the w_j in the same buffer, its offset
  in `layout`'s fourth row (only then has layout four rows). R = 1: the row u_j of
  W_j(s) = u_j · x_j(s); R = M: module j's block of the arbiter, Q_arb(s, i) = Σ_j
  block_j[i] · x_j(s), summed in module order.
- arb (2, M) float64: row 0 the priority factors p_j of the choice (read with PRIORITY),
  row 1 what the acting rule compared in the last state chosen in: W_j (W_VALUES, 0 for a
  module without features) or Q_arb(·, j) (ARBITER), unweighted.
- picks (2,) int64: the module arbi_q obeys in s, then in s' (-1: not chosen yet).

Numerics are numpy's, bit for bit: Q_j(s, a) sums w_j[a, idx] in numpy's pairwise
order (`_sum`), modules add up in module order, ties compare exactly.
"""

from __future__ import annotations

import numpy as np

from qdcli.compiled import jit

# Kernel flags (one int, so that a step is one call).
RECORD = 1  # count the obey statistics of the choice in s'
LEARN = 2  # TD update of (s, a)
TERMINAL = 4  # the target is the reward alone
OWN_GREEDY = 8  # bootstrap on max_b Q_j(s', b) (modular_q), not Q_j(s', a')
JOINT = 16  # one TD error on the summed reward (monolithic)
TOP = 32  # greedy candidates: the top module's greedy actions (top_q), not the sum's
# The learned arbitrations, each one bit in the acting flags and in the learning ones:
W_VALUES = 64  # act: greedy actions of the modules with the highest W_j; learn: W update
ARBITER = 128  # act: the arbiter's module's greedy action; record: s' becomes s in picks;
# learn: the arbiter's Sarsa(0) update
PRIORITY = 256  # act: weigh each module in the comparison by its factor arb[0, j]

BAD_INDEX = -1  # q_values' answer when an index is outside its module's features


def pack(features) -> np.ndarray:
    """Per-module active indices -> one int64 array: counts, then the indices."""
    return np.concatenate(([len(f) for f in features], *features)).astype(np.int64, copy=False)


@jit
def _block_sum(w, base, feats, lo, n):
    # numpy's pairwise_sum (numpy/_core/src/umath/loops_utils.h.src) of
    # w[base + feats[lo:lo + n]]: plain left-to-right below 8 terms, 8 accumulators up
    # to 128, halves (rounded to a multiple of 8) beyond.
    if n < 8:
        res = -0.0
        for k in range(lo, lo + n):
            res += w[base + feats[k]]
        return res
    if n <= 128:
        r0 = w[base + feats[lo]]
        r1 = w[base + feats[lo + 1]]
        r2 = w[base + feats[lo + 2]]
        r3 = w[base + feats[lo + 3]]
        r4 = w[base + feats[lo + 4]]
        r5 = w[base + feats[lo + 5]]
        r6 = w[base + feats[lo + 6]]
        r7 = w[base + feats[lo + 7]]
        k = 8
        stop = n - n % 8
        while k < stop:
            i = lo + k
            r0 += w[base + feats[i]]
            r1 += w[base + feats[i + 1]]
            r2 += w[base + feats[i + 2]]
            r3 += w[base + feats[i + 3]]
            r4 += w[base + feats[i + 4]]
            r5 += w[base + feats[i + 5]]
            r6 += w[base + feats[i + 6]]
            r7 += w[base + feats[i + 7]]
            k += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while k < n:
            res += w[base + feats[lo + k]]
            k += 1
        return res
    half = n // 2
    half -= half % 8
    return _block_sum(w, base, feats, lo, half) + _block_sum(w, base, feats, lo + half, n - half)


@jit
def q_values(w, layout, feats, q, ties, arb, flags):
    """Fill q (M + 1, A): rows 0..M-1 Q_j(s, ·) (0 for a module without features), row
    M their sum over modules with features, in module order (0 if none). Write the
    greedy candidates, ascending, to ties[:k] and return k: argmax of the sum, or with
    TOP the greedy actions of every module holding the largest single Q value (all
    actions if no module has features), with W_VALUES those of the modules with the
    highest W_j (`_w_candidates`), with ARBITER the modules (not actions) with the
    highest Q_arb (`_arbiter_candidates`). PRIORITY: module j's Q values (its W value,
    the arbiter's value of obeying it) count p_j = arb[0, j] times in the sum and the
    comparisons; q's rows 0..M-1 stay unweighted. BAD_INDEX if an index is out of range."""
    m = layout.shape[1]
    n_actions = q.shape[1]
    total = q[m]
    total[:] = 0.0
    pos = m
    top = -np.inf
    competing = False
    weighted = flags & PRIORITY
    for j in range(m):
        n = feats[j]
        size = layout[1, j]
        for k in range(pos, pos + n):
            if feats[k] < 0 or feats[k] >= size:
                return BAD_INDEX
        if n == 0:
            q[j, :] = 0.0
            continue
        base = layout[0, j]
        for a in range(n_actions):
            q[j, a] = _block_sum(w, base + a * size, feats, pos, n)
        if weighted:
            p = arb[0, j]
            for a in range(n_actions):
                if competing:
                    total[a] += p * q[j, a]
                else:
                    total[a] = p * q[j, a]
                top = max(top, p * q[j, a])
        else:
            if competing:
                for a in range(n_actions):
                    total[a] += q[j, a]
            else:
                total[:] = q[j]
            for a in range(n_actions):
                top = max(top, q[j, a])
        competing = True
        pos += n
    k = 0
    if flags & W_VALUES:
        return _w_candidates(w, layout, feats, q, ties, arb, weighted)
    if flags & ARBITER:
        return _arbiter_candidates(w, layout, feats, ties, arb, weighted)
    if flags & TOP:
        for a in range(n_actions):
            hit = not competing
            for j in range(m):
                if feats[j] and (arb[0, j] * q[j, a] if weighted else q[j, a]) == top:
                    hit = True
            if hit:
                ties[k] = a
                k += 1
        return k
    best = total.max()
    for a in range(n_actions):
        if total[a] == best:
            ties[k] = a
            k += 1
    return k


@jit
def _w_candidates(w, layout, feats, q, ties, arb, weighted):
    """W_VALUES' greedy candidates (agent/arbitrators.py, w_learning): arb[1, j] = W_j of
    every module (0 without features), then the greedy actions of every module with
    features whose (weighted) W_j is the highest, ascending; all actions if none has."""
    m = layout.shape[1]
    best = -np.inf
    competing = False
    pos = m
    for j in range(m):
        n = feats[j]
        arb[1, j] = _block_sum(w, layout[3, j], feats, pos, n) if n else 0.0
        if n:
            best = max(best, arb[0, j] * arb[1, j] if weighted else arb[1, j])
            competing = True
        pos += n
    k = 0
    for a in range(q.shape[1]):
        hit = not competing
        for j in range(m):
            w_j = arb[0, j] * arb[1, j] if weighted else arb[1, j]
            if feats[j] and w_j == best and q[j, a] == q[j].max():
                hit = True
        if hit:
            ties[k] = a
            k += 1
    return k


@jit
def _blocks_sum(w, layout, feats, row, k):
    """Σ_i block_i[k] · x_i(s) over every module i, in module order, block i starting at
    w[layout[row, i]] (0 if s has no features): row 0, the joint Q(s, k) of monolithic's
    blocks; row 3, the arbiter's Q_arb(s, k)."""
    m = layout.shape[1]
    value = 0.0
    pos = m
    for i in range(m):
        n = feats[i]
        if n:
            value += _block_sum(w, layout[row, i] + k * layout[1, i], feats, pos, n)
        pos += n
    return value


@jit
def _arbiter_q(w, layout, feats, j):
    """Q_arb(s, j) = Σ_i block_i[j] · x_i(s), summed in module order (0 if s has no
    features)."""
    return _blocks_sum(w, layout, feats, 3, j)


@jit
def _arbiter_candidates(w, layout, feats, ties, arb, weighted):
    """ARBITER's greedy candidates (agent/arbitrators.py, arbi_q): arb[1, j] = Q_arb(s, j)
    of every module j, then the modules whose (weighted) value is the highest, ascending."""
    m = layout.shape[1]
    best = -np.inf
    for j in range(m):
        arb[1, j] = _arbiter_q(w, layout, feats, j)
        best = max(best, arb[0, j] * arb[1, j] if weighted else arb[1, j])
    k = 0
    for j in range(m):
        if (arb[0, j] * arb[1, j] if weighted else arb[1, j]) == best:
            ties[k] = j
            k += 1
    return k


@jit
def greedy_actions(q, j, ties):
    """Module j's greedy actions (q[j]'s maxima, exact), ascending, into ties[:k]; k."""
    best = q[j].max()
    k = 0
    for a in range(q.shape[1]):
        if q[j, a] == best:
            ties[k] = a
            k += 1
    return k


@jit
def settle(rng, k, q, ties, picks, choose_flags):
    """The choice a kernel left to the generator by answering -k (k candidates in
    ties[:k]): one uniform draw; for arbi_q with its module not chosen yet (picks[1] <
    0), the draw picks the module (into picks[1]), then a second one among its greedy
    actions if they tie. The agent's Python verbs draw the same (ModularAgent._settle)."""
    pick = ties[rng.integers(0, k)]
    if not choose_flags & ARBITER or picks[1] >= 0:
        return pick
    picks[1] = pick
    k = greedy_actions(q, pick, ties)
    return ties[0] if k == 1 else ties[rng.integers(0, k)]


@jit
def priority_factors(index, at, v, arb):
    """Module j's priority factor into arb[0, j] from the game variables v (observation
    VARIABLES order): index (M, 2) int64 holds per module the variable's position in v
    (-1: no priority, factor 1) and its number n of breakpoints at[j, :n] (value, factor),
    values increasing. The factor is piecewise linear through them, constant beyond the
    ends; between two it is np.interp's: slope (f1 - f0) / (x1 - x0) times (v - x0) plus
    f0, and exactly f0 at a breakpoint x0."""
    for j in range(index.shape[0]):
        i, n = index[j, 0], index[j, 1]
        if i < 0:
            arb[0, j] = 1.0
            continue
        x = v[i]
        if x <= at[j, 0, 0]:
            arb[0, j] = at[j, 0, 1]
            continue
        if x >= at[j, n - 1, 0]:
            arb[0, j] = at[j, n - 1, 1]
            continue
        b = 1
        while at[j, b, 0] <= x:
            b += 1
        x0, f0, x1, f1 = at[j, b - 1, 0], at[j, b - 1, 1], at[j, b, 0], at[j, b, 1]
        arb[0, j] = f0 if x == x0 else (f1 - f0) / (x1 - x0) * (x - x0) + f0


@jit
def record_and_learn(w, layout, s, action, s2, action2, q2, arb, picks, rewards, counters, step,
                     flags):  # fmt: skip
    """One transition's bookkeeping, in place.

    RECORD: the obey statistics of choosing action2 in s2 (counters (2, M): steps with
    signal, of which obeyed; signal = an active feature other than the bias; obeyed =
    Q_j(s2, action2) is one of module j's greedy values). LEARN: Sarsa(0) on (s, action)
    with per-module rewards, step = (gamma, alpha, normalize) and, unless TERMINAL, the
    bootstrap Q_j(s2, action2) (OWN_GREEDY: max_b Q_j(s2, b)) from q2; JOINT: one TD
    error on the summed reward over every module's features (monolithic). W_VALUES: the
    W update of every module not obeyed in s (w_learning). ARBITER: with LEARN the
    arbiter's Sarsa(0) on (s, picks[0]) bootstrapping on arb[1, picks[1]] = Q_arb(s2,
    picks[1]); learning or not, then picks[0] = picks[1] (s2 becomes s).
    """
    m = layout.shape[1]
    if flags & RECORD:
        for j in range(m):
            n = s2[j]
            if n == 0:
                continue
            lo = m
            for i in range(j):
                lo += s2[i]
            if n > 1 or s2[lo] != layout[2, j]:
                counters[0, j] += 1
                if q2[j, action2] == q2[j].max():
                    counters[1, j] += 1
    if not flags & LEARN:
        if flags & ARBITER:
            picks[0] = picks[1]
        return
    gamma, alpha, normalize = step[0], step[1], step[2] != 0.0
    terminal = flags & TERMINAL
    if flags & ARBITER:
        _learn_arbiter(w, layout, s, picks[0], arb[1, picks[1]] if not terminal else 0.0,
                       rewards, gamma, alpha, normalize, terminal)  # fmt: skip
        picks[0] = picks[1]
    if flags & JOINT:
        q_next = 0.0
        if not terminal:
            for j in range(m):
                q_next += q2[j, action2]
        _joint_sarsa(w, layout, s, 0, action, q_next, rewards, gamma, alpha, normalize, terminal)
        return
    pos = m
    for j in range(m):
        n = s[j]
        if n == 0:
            continue
        if terminal:
            target = rewards[j]
        elif flags & OWN_GREEDY:
            target = rewards[j] + gamma * q2[j].max()
        else:
            target = rewards[j] + gamma * q2[j, action2]
        lr = alpha / n if normalize and n > 1 else alpha
        base = layout[0, j] + action * layout[1, j]
        if flags & W_VALUES:
            _learn_w(w, layout, s, j, pos, action, q2.shape[1], target, lr)
        d = lr * (target - _block_sum(w, base, s, pos, n))
        for k in range(pos, pos + n):
            w[base + s[k]] = w[base + s[k]] + d
        pos += n


@jit
def _learn_w(w, layout, s, j, pos, action, n_actions, target, lr):
    """w_learning's W update of module j (features s[pos:pos + n]) after `action` in s,
    before its Q update: if Q_j(s, action) < max_b Q_j(s, b) (j not obeyed), u_j moves
    by lr · ((max_b Q_j(s, b) − target) − W_j(s)) on the active features."""
    n, size = s[j], layout[1, j]
    q_taken = _block_sum(w, layout[0, j] + action * size, s, pos, n)
    best = q_taken
    for b in range(n_actions):
        best = max(best, _block_sum(w, layout[0, j] + b * size, s, pos, n))
    if q_taken < best:
        u = layout[3, j]
        d = lr * ((best - target) - _block_sum(w, u, s, pos, n))
        for k in range(pos, pos + n):
            w[u + s[k]] = w[u + s[k]] + d


@jit
def _learn_arbiter(w, layout, s, j, q_next, rewards, gamma, alpha, normalize, terminal):
    """arbi_q's Sarsa(0) on Q_arb(s, j): target Σ_i r_i (+ γ q_next unless terminal), one
    step α (α / total active features of s with normalize) on every active feature of
    row j of every module's arbiter block. Nothing without features in s."""
    _joint_sarsa(w, layout, s, 3, j, q_next, rewards, gamma, alpha, normalize, terminal)


@jit
def _joint_sarsa(w, layout, s, row, k, q_next, rewards, gamma, alpha, normalize, terminal):
    """One Sarsa(0) step on Σ_i block_i[k] · x_i(s) (`_blocks_sum`: row 0, monolithic's
    joint Q(s, k); row 3, the arbiter's Q_arb(s, k)) towards Σ_i r_i + γ q_next (the
    rewards alone if terminal), with one step α (α / total active features of s with
    normalize) on every active feature of every block. Nothing without features in s."""
    m = layout.shape[1]
    total_n = 0
    for i in range(m):
        total_n += s[i]
    if total_n == 0:
        return
    target = 0.0
    for i in range(m):
        target += rewards[i]
    if not terminal:
        target += gamma * q_next
    lr = alpha / total_n if normalize and total_n > 1 else alpha
    d = lr * (target - _blocks_sum(w, layout, s, row, k))
    pos = m
    for i in range(m):
        base = layout[row, i] + k * layout[1, i]
        for x in range(pos, pos + s[i]):
            w[base + s[x]] = w[base + s[x]] + d
        pos += s[i]


@jit
def choose_and_learn(w, layout, s, action, s2, q, ties, arb, picks, rewards, returns, counters,
                     step, flags, choose_flags, explore_action):  # fmt: skip
    """A non-terminal transition in one call: the rewards added to the episode's returns
    (per module, in step order), `q_values` in s2, the choice, then
    `record_and_learn` of (s, action, s2, choice). explore_action: the ε-greedy draw's
    action (ARBITER: its module), or -1 for the greedy one. Returns the choice,
    BAD_INDEX, or -k when k > 1 greedy candidates tie (ties[:k]; nothing recorded or
    learned yet: the caller draws with `settle` and calls record_and_learn itself, so the
    generator is used in the same order). ARBITER: the module obeyed goes to picks[1]
    (-1 while its candidates tie), the choice is its greedy action."""
    for j in range(returns.shape[0]):
        returns[j] += rewards[j]
    k = q_values(w, layout, s2, q, ties, arb, choose_flags)
    if k == BAD_INDEX:
        return BAD_INDEX
    if choose_flags & ARBITER:
        picks[1] = -1
        if explore_action >= 0:
            picks[1] = explore_action
        elif k == 1:
            picks[1] = ties[0]
        else:
            return -k
        k = greedy_actions(q, picks[1], ties)
        if k > 1:
            return -k
        choice = ties[0]
    elif explore_action >= 0:
        choice = explore_action
    elif k == 1:
        choice = ties[0]
    else:
        return -k
    record_and_learn(w, layout, s, action, s2, choice, q, arb, picks, rewards, counters, step,
                     flags)  # fmt: skip
    return choice


_warm = False


def warm_up() -> None:
    """Compile the kernels (or load them from the on-disk cache) now, once per process,
    so that the one-time cost lands at agent construction, not in its first steps."""
    global _warm
    if _warm:
        return
    w, layout, s = np.zeros(2), np.array([[0], [1], [-1]], np.int64), pack([np.zeros(1, np.intp)])
    q, ties, obey = np.zeros((2, 2)), np.zeros(2, np.int64), np.zeros((2, 1), np.int64)
    arb, picks = np.ones((2, 1)), np.zeros(2, np.int64)
    q_values(w, layout, s, q, ties, arb, 0)
    record_and_learn(w, layout, s, 0, s, 0, q, arb, picks, q[0], obey, np.zeros(3), RECORD | LEARN)
    choose_and_learn(
        w, layout, s, 0, s, q, ties, arb, picks, q[0], np.zeros(1), obey, np.zeros(3), LEARN, 0,
        -1,
    )  # fmt: skip
    _warm = True
