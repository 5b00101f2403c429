"""Compiled per-step kernels of the agent: Q values, the greedy choice, the TD update.

Why compiled: a learning step is ~5 tiny modules x ~6 actions; as numpy calls it is
call overhead (take, sum, tolist per module), ~10 us of a ~30 us budget. One kernel
call does all modules at once (numba: see qdcli/compiled.py).

Layouts (all int64 / float64, C order):
- weights: every module's w_j (n_actions, n_j) back to back in one flat float64 buffer;
  `layout` (3, M) holds per module its offset there, n_j, and its bias column (-1: none).
- features: one int64 array, the M per-module active counts first, then the indices of
  module 0, module 1, ... (see `pack`).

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
def q_values(w, layout, feats, q, ties, flags):
    """Fill q (M + 1, A): rows 0..M-1 Q_j(s, ·) (0 for a module without features), row
    M their sum over modules with features, in module order (0 if none). Write the
    greedy candidates, ascending, to ties[:k] and return k: argmax of the sum, or with
    TOP the greedy actions of every module holding the largest single Q value (all
    actions if no module has features). BAD_INDEX if an index is out of range."""
    m = layout.shape[1]
    n_actions = q.shape[1]
    total = q[m]
    total[:] = 0.0
    pos = m
    top = -np.inf
    competing = False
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
        if competing:
            for a in range(n_actions):
                total[a] += q[j, a]
        else:
            total[:] = q[j]
        competing = True
        for a in range(n_actions):
            top = max(top, q[j, a])
        pos += n
    k = 0
    if flags & TOP:
        for a in range(n_actions):
            hit = not competing
            for j in range(m):
                if feats[j] and q[j, a] == top:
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
def record_and_learn(w, layout, s, action, s2, action2, q2, rewards, counters, step, flags):
    """One transition's bookkeeping, in place.

    RECORD: the obey statistics of choosing action2 in s2 (counters (2, M): steps with
    signal, of which obeyed; signal = an active feature other than the bias; obeyed =
    Q_j(s2, action2) is one of module j's greedy values). LEARN: Sarsa(0) on (s, action)
    with per-module rewards, step = (gamma, alpha, normalize) and, unless TERMINAL, the
    bootstrap Q_j(s2, action2) (OWN_GREEDY: max_b Q_j(s2, b)) from q2; JOINT: one TD
    error on the summed reward over every module's features (monolithic).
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
        return
    gamma, alpha, normalize = step[0], step[1], step[2] != 0.0
    terminal = flags & TERMINAL
    if flags & JOINT:
        q_sa = 0.0
        total_n = 0
        pos = m
        for j in range(m):
            n = s[j]
            if n:
                q_sa += _block_sum(w, layout[0, j] + action * layout[1, j], s, pos, n)
                total_n += n
            pos += n
        if total_n == 0:
            return
        target = 0.0
        for j in range(m):
            target += rewards[j]
        if not terminal:
            q_next = 0.0
            for j in range(m):
                q_next += q2[j, action2]
            target += gamma * q_next
        lr = alpha / total_n if normalize and total_n > 1 else alpha
        d = lr * (target - q_sa)
        pos = m
        for j in range(m):
            base = layout[0, j] + action * layout[1, j]
            for k in range(pos, pos + s[j]):
                w[base + s[k]] = w[base + s[k]] + d
            pos += s[j]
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
        d = lr * (target - _block_sum(w, base, s, pos, n))
        for k in range(pos, pos + n):
            w[base + s[k]] = w[base + s[k]] + d
        pos += n


@jit
def choose_and_learn(w, layout, s, action, s2, q, ties, rewards, returns, counters, step, flags,
                     choose_flags, explore_action):  # fmt: skip
    """A non-terminal transition in one call: the rewards added to the episode's returns
    (per module, in step order), `q_values` in s2, the choice, then
    `record_and_learn` of (s, action, s2, choice). explore_action: the ε-greedy draw's
    action, or -1 for the greedy one. Returns the choice, BAD_INDEX, or -k when k > 1
    greedy candidates tie (ties[:k]; nothing recorded or learned yet: the caller draws
    one and calls record_and_learn itself, so the generator is used in the same order)."""
    for j in range(returns.shape[0]):
        returns[j] += rewards[j]
    k = q_values(w, layout, s2, q, ties, choose_flags)
    if k == BAD_INDEX:
        return BAD_INDEX
    if explore_action >= 0:
        choice = explore_action
    elif k == 1:
        choice = ties[0]
    else:
        return -k
    record_and_learn(w, layout, s, action, s2, choice, q, rewards, counters, step, flags)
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
    q_values(w, layout, s, q, ties, 0)
    record_and_learn(w, layout, s, 0, s, 0, q, q[0], obey, np.zeros(3), RECORD | LEARN)
    choose_and_learn(
        w, layout, s, 0, s, q, ties, q[0], np.zeros(1), obey, np.zeros(3), LEARN, 0, -1
    )
    _warm = True
