"""The compiled agent kernels against the numpy expressions they replace, bit for bit."""

import numpy as np

from qdcli.agent import kernels

# The arbitration array (kernels.py): priority factors 1, read only with PRIORITY.
ONES = np.ones((2, 8))


def test_q_values_sum_in_numpys_order_for_every_length():
    # numpy sums left to right below 8 terms, pairwise with 8 accumulators up to 128 and
    # in halves beyond: values spread over 12 orders of magnitude expose any other order.
    rng = np.random.default_rng(5)
    n_actions, size = 6, 320
    w = rng.standard_normal(n_actions * size) * 10.0 ** rng.integers(-6, 7, n_actions * size)
    layout = np.array([[0], [size], [-1]], np.int64)
    q = np.zeros((2, n_actions))
    ties = np.zeros(n_actions, np.int64)
    for n in [*range(0, 40), 127, 128, 129, 200, 320]:
        for _ in range(20):
            f = rng.permutation(size)[:n]
            k = kernels.q_values(w, layout, kernels.pack([f]), q, ties, ONES, 0)
            expected = w.reshape(n_actions, size).take(f, axis=1).sum(axis=1)
            np.testing.assert_array_equal(q[0], expected)
            np.testing.assert_array_equal(q[1], expected)  # the total of one module
            assert ties[:k].tolist() == np.flatnonzero(expected == expected.max()).tolist()


def test_top_candidates_and_bad_indices():
    # Two modules, 3 actions, 2 features each; module 1 holds the single largest value.
    w = np.array([[5.0, 0], [1, 0], [5, 0], [0, 9], [9, 0], [0, 0]]).ravel()
    layout = np.array([[0, 6], [2, 2], [-1, -1]], np.int64)
    q = np.zeros((3, 3))
    ties = np.zeros(3, np.int64)
    s = kernels.pack([np.array([0]), np.array([0, 1])])
    k = kernels.q_values(w, layout, s, q, ties, ONES, kernels.TOP)
    assert q.tolist() == [[5, 1, 5], [9, 9, 0], [14, 10, 5]]
    assert ties[:k].tolist() == [0, 1]  # module 1's greedy actions
    assert ties[: kernels.q_values(w, layout, s, q, ties, ONES, 0)].tolist() == [0]
    for bad in ([np.array([2]), np.array([0])], [np.array([0]), np.array([-1])]):
        bad_s = kernels.pack(bad)
        assert kernels.q_values(w, layout, bad_s, q, ties, ONES, 0) == kernels.BAD_INDEX


# ------------------------------------------------- the learned arbitrations, by hand
#
# Two modules, 3 actions: module a has 3 features, module b 2. Q blocks back to back,
# then the arbitration weights (layout's fourth row). In s (a: {0, 2}, b: {1}):
# Q_a = [4, 0, 1], Q_b = [1, 0, 0]; in s' (a: {1}, b: {0}): Q_a = [2, 0, 0.5], Q_b = [0, 4, 0].
W_A = [[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5]]
W_B = [[0.0, 1.0], [4.0, 0.0], [0.0, 0.0]]
S = kernels.pack([np.array([0, 2]), np.array([1])])
S2 = kernels.pack([np.array([1]), np.array([0])])
R = np.array([1.0, -2.0])
STEP = np.array([0.9, 0.5, 0.0])  # gamma, alpha, normalize


def arrays(extra_a, extra_b):
    """(w, layout) with the arbitration blocks extra_a (rows, 3) and extra_b (rows, 2)."""
    ea, eb = np.array(extra_a, float), np.array(extra_b, float)
    w = np.concatenate([np.ravel(W_A), np.ravel(W_B), ea.ravel(), eb.ravel()])
    layout = np.array([[0, 9], [3, 2], [-1, -1], [15, 15 + ea.size]], np.int64)
    return w, layout


def scratch(m=2, n_actions=3):
    """q, ties, arb (factors 1), picks, obey counters."""
    return (np.zeros((m + 1, n_actions)), np.zeros(max(m, n_actions), np.int64), np.ones((2, m)),
            np.full(2, -1, np.int64), np.zeros((2, m), np.int64))  # fmt: skip


def test_w_learning_moves_the_w_values_of_the_modules_not_obeyed_by_hand():
    w, layout = arrays([[0.1, 0.2, 0.3]], [[1.0, -1.0]])
    q, ties, arb, picks, obey = scratch()
    kernels.q_values(w, layout, S2, q, ties, arb, kernels.W_VALUES)  # q = Q(s', ·)
    flags = kernels.LEARN | kernels.OWN_GREEDY | kernels.W_VALUES
    kernels.record_and_learn(w, layout, S, 2, S2, 0, q, arb, picks, R, obey, STEP, flags)
    u_a, u_b = w[15:18], w[18:20]
    # Action 2 in s: neither module's greedy action (a: 0, b: 0), so both lost.
    # a: target 1 + 0.9 * max Q_a(s') = 2.8; d = max Q_a(s) - 2.8 = 4 - 2.8 = 1.2;
    #    W_a(s) = 0.1 + 0.3 = 0.4 -> u_a[{0, 2}] += 0.5 * (1.2 - 0.4) = 0.4
    np.testing.assert_allclose(u_a, [0.5, 0.2, 0.7])
    # b: target -2 + 0.9 * 4 = 1.6; d = 1 - 1.6 = -0.6; W_b(s) = -1 -> += 0.5 * 0.4 = 0.2
    np.testing.assert_allclose(u_b, [1.0, -0.8])
    # Q-learning as modular_q: w_a[2, {0, 2}] += 0.5 * (2.8 - 1), w_b[2, 1] += 0.5 * 1.6
    np.testing.assert_allclose(w[6:9], [1.4, 0.5, 1.4])
    np.testing.assert_allclose(w[9:15].reshape(3, 2)[2], [0.0, 0.8])


def test_w_learning_leaves_an_obeyed_modules_w_alone_and_a_terminal_has_no_bootstrap():
    w, layout = arrays([[0.1, 0.2, 0.3]], [[1.0, -1.0]])
    q, ties, arb, picks, obey = scratch()
    kernels.q_values(w, layout, S2, q, ties, arb, kernels.W_VALUES)
    flags = kernels.LEARN | kernels.OWN_GREEDY | kernels.W_VALUES
    before = w.copy()
    kernels.record_and_learn(w, layout, S, 0, S2, 0, q, arb, picks, R, obey, STEP, flags)
    np.testing.assert_array_equal(w[15:], before[15:])  # action 0: both modules' greedy
    # Terminal after action 1 in s, normalized (alpha / 2 for a's two features): a lost
    # (d = 4 - 1 = 3, W_a = 0.4), b lost (d = 1 - (-2) = 3, W_b = -1).
    step = np.array([0.9, 0.5, 1.0])
    w2 = before.copy()
    kernels.record_and_learn(w2, layout, S, 1, S, 0, q, arb, picks, R, obey, step,
                             flags | kernels.TERMINAL)  # fmt: skip
    np.testing.assert_allclose(w2[15:18], [0.1 + 0.25 * 2.6, 0.2, 0.3 + 0.25 * 2.6])
    np.testing.assert_allclose(w2[18:20], [1.0, -1.0 + 0.5 * 4.0])


def test_w_learning_acts_by_the_modules_with_the_highest_w():
    # s: W_a = 0.1 + 0.3 = 0.4, W_b = u_b[1].
    q, ties, arb, _, _ = scratch()
    w, layout = arrays([[0.1, 0.2, 0.3]], [[0.0, 0.3]])
    k = kernels.q_values(w, layout, S, q, ties, arb, kernels.W_VALUES)
    assert ties[:k].tolist() == [0] and arb[1].tolist() == [0.4, 0.3]  # a wins: its action 0
    # b's W is higher: b's greedy action; in s' (Q_b = [0, 4, 0]) that is 1, the sum's 1 too.
    w, layout = arrays([[0.1, 0.2, 0.3]], [[0.5, 0.3]])
    k = kernels.q_values(w, layout, S2, q, ties, arb, kernels.W_VALUES)
    assert ties[:k].tolist() == [1]
    # a in s' has W_a = 0.2 < 0.5 = W_b; equal W values: both winners' greedy actions.
    w, layout = arrays([[0.1, 0.5, 0.3]], [[0.5, 0.3]])
    k = kernels.q_values(w, layout, S2, q, ties, arb, kernels.W_VALUES)
    assert ties[:k].tolist() == [0, 1]
    # A module without features does not compete, whatever its weights; with none, all.
    s_a_only = kernels.pack([np.array([1]), np.array([], np.int64)])
    w, layout = arrays([[0.1, 0.2, 0.3]], [[9.0, 9.0]])
    k = kernels.q_values(w, layout, s_a_only, q, ties, arb, kernels.W_VALUES)
    assert ties[:k].tolist() == [0] and arb[1].tolist() == [0.2, 0.0]
    nothing = kernels.pack([np.array([], np.int64), np.array([], np.int64)])
    assert kernels.q_values(w, layout, nothing, q, ties, arb, kernels.W_VALUES) == 3
    # Priorities scale the W values: b at twice its W (0.6) beats a's 0.4 in s.
    arb[0] = [1.0, 2.0]
    w, layout = arrays([[0.1, 0.2, 0.3]], [[0.0, 0.3]])
    flags = kernels.W_VALUES | kernels.PRIORITY
    assert ties[: kernels.q_values(w, layout, S, q, ties, arb, flags)].tolist() == [0]  # b: 0
    w, layout = arrays([[0.1, 0.2, 0.3]], [[0.3, 0.0]])  # in s' b's W = 0.3 -> 0.6 > 0.2
    assert ties[: kernels.q_values(w, layout, S2, q, ties, arb, flags)].tolist() == [1]
    arb[0] = [4.0, 2.0]  # a: 0.8 > 0.6
    assert ties[: kernels.q_values(w, layout, S2, q, ties, arb, flags)].tolist() == [0]


def test_the_arbiter_picks_modules_and_learns_sarsa_on_the_summed_reward_by_hand():
    # The arbiter's blocks: rows "obey a", "obey b". Q_arb(s, j) = block_a[j] . x_a(s) +
    # block_b[j] . x_b(s): s (a: {0, 2}, b: {1}) -> obey a: 1 + 3 + 2 = 6, obey b: 0 + 0 + 5.
    w, layout = arrays([[1.0, 9.0, 3.0], [0.0, 1.0, 0.0]], [[0.5, 2.0], [7.0, 5.0]])
    q, ties, arb, picks, obey = scratch()
    k = kernels.q_values(w, layout, S, q, ties, arb, kernels.ARBITER)
    assert ties[:k].tolist() == [0] and arb[1].tolist() == [6.0, 5.0]  # modules, not actions
    arb[0] = [1.0, 1.5]  # priorities weigh the arbiter's values: 6 < 7.5
    assert ties[: kernels.q_values(w, layout, S, q, ties, arb, kernels.ARBITER | kernels.PRIORITY)
                ].tolist() == [1]  # fmt: skip
    arb[0] = 1.0
    # s' (a: {1}, b: {0}): obey a: 9 + 0.5 = 9.5, obey b: 1 + 7 = 8. Sarsa on (s, obey b)
    # with the next choice obey a: target (1 - 2) + 0.9 * 9.5 = 7.55, Q_arb(s, b) = 5.
    picks[:] = (-1, -1)
    explore = -1
    returns = np.zeros(2)
    flags = kernels.LEARN | kernels.OWN_GREEDY | kernels.ARBITER
    picks[0] = 1
    choice = kernels.choose_and_learn(w, layout, S, 1, S2, q, ties, arb, picks, R, returns,
                                      obey, STEP, flags, kernels.ARBITER, explore)  # fmt: skip
    assert choice == 0  # obey a in s': its greedy action in s' (Q_a = [2, 0, 0.5])
    assert picks.tolist() == [0, 0]  # s' became s
    d = 0.5 * (7.55 - 5.0)
    np.testing.assert_allclose(w[15:21].reshape(2, 3), [[1, 9, 3], [d, 1, d]])
    np.testing.assert_allclose(w[21:25].reshape(2, 2), [[0.5, 2.0], [7.0, 5.0 + d]])
    # Normalized: alpha / 3 active features of s; terminal: the summed reward alone.
    w, layout = arrays([[1.0, 9.0, 3.0], [0.0, 1.0, 0.0]], [[0.5, 2.0], [7.0, 5.0]])
    picks[:] = (0, -1)
    kernels.record_and_learn(w, layout, S, 0, S, 0, q, arb, picks, R, obey,
                             np.array([0.9, 0.5, 1.0]), flags | kernels.TERMINAL)  # fmt: skip
    d = 0.5 / 3 * (-1.0 - 6.0)
    np.testing.assert_allclose(w[15:21].reshape(2, 3), [[1 + d, 9, 3 + d], [0, 1, 0]])
    np.testing.assert_allclose(w[21:25].reshape(2, 2), [[0.5, 2.0 + d], [7.0, 5.0]])


def test_the_arbiters_ties_and_exploration_go_through_the_generator():
    # Equal arbiter values (the blocks start equal): choose_and_learn leaves the module to
    # `settle`, which draws it, then draws among its greedy actions if they tie.
    w, layout = arrays([[1.0, 1.0, 1.0]] * 2, [[1.0, 1.0]] * 2)
    q, ties, arb, picks, obey = scratch()
    args = (R, np.zeros(2), obey, STEP, kernels.ARBITER, kernels.ARBITER)
    answer = kernels.choose_and_learn(w, layout, S, 0, S2, q, ties, arb, picks, *args, -1)
    assert answer == -2 and picks[1] == -1 and ties[:2].tolist() == [0, 1]
    draws = set()
    for seed in range(40):
        p = picks.copy()
        rng, twin = np.random.default_rng(seed), np.random.default_rng(seed)
        a = kernels.settle(rng, 2, q, ties.copy(), p, kernels.ARBITER)
        j = int(twin.integers(2))
        assert p[1] == j and a == (0 if j == 0 else 1)  # s': Q_a -> 0, Q_b -> 1
        assert rng.bit_generator.state == twin.bit_generator.state  # one draw: no action tie
        draws.add(j)
    assert draws == {0, 1}
    # Explored: the module is given (picks[1]); its greedy action is taken.
    assert kernels.choose_and_learn(w, layout, S, 0, S2, q, ties, arb, picks, *args, 1) == 1
    assert picks.tolist() == [1, 1]


def test_priority_weighting_changes_the_argmax_exactly_when_expected():
    # In s: Q_a = [4, 0, 1], Q_b = [1, 5, 0]. Weighted sum p_a Q_a + Q_b: action 0 scores
    # 4 p_a + 1, action 1 scores 5: action 0 iff p_a > 1, a tie at p_a = 1 exactly.
    w_b = [[0.0, 1.0], [0.0, 5.0], [0.0, 0.0]]
    w = np.concatenate([np.ravel(W_A), np.ravel(w_b)])
    layout = np.array([[0, 9], [3, 2], [-1, -1]], np.int64)
    q, ties, arb, _, _ = scratch()
    for p_a in (0.0, 0.5, 0.999999, 1.0, 1.000001, 2.0):
        arb[0] = [p_a, 1.0]
        k = kernels.q_values(w, layout, S, q, ties, arb, kernels.PRIORITY)
        expected = [0] if p_a > 1 else [1] if p_a < 1 else [0, 1]
        assert ties[:k].tolist() == expected, p_a
        assert q[:2].tolist() == [[4, 0, 1], [1, 5, 0]]  # the module rows stay unweighted
    # top_q compares p_j Q_j: b's 5 tops a's 4 until p_a > 1.25.
    for p_a, expected in ((1.0, [1]), (1.25, [0, 1]), (1.3, [0])):
        arb[0] = [p_a, 1.0]
        k = kernels.q_values(w, layout, S, q, ties, arb, kernels.TOP | kernels.PRIORITY)
        assert ties[:k].tolist() == expected, p_a
    # Random weights and factors: the weighted sum in module order, bit for bit.
    rng = np.random.default_rng(0)
    for _ in range(200):
        w = rng.normal(size=15).round(1)
        arb[0] = rng.choice([0.0, 0.5, 1.0, 3.0], 2)
        k = kernels.q_values(w, layout, S, q, ties, arb, kernels.PRIORITY)
        qa = w[:9].reshape(3, 3)[:, [0, 2]].sum(axis=1)
        qb = w[9:].reshape(3, 2)[:, 1]
        total = arb[0, 0] * qa
        total += arb[0, 1] * qb
        assert ties[:k].tolist() == np.flatnonzero(total == total.max()).tolist()


def test_priority_factors_are_np_interp_and_one_without_a_priority():
    rng = np.random.default_rng(1)
    xs, fs = np.array([0.0, 30.0, 50.0, 100.0]), np.array([3.0, 2.5, 1.0, 1.0])
    index = np.array([[0, 4], [-1, 0], [2, 1]], np.int64)  # health; none; shells (one point)
    at = np.zeros((3, 4, 2))
    at[0] = np.stack([xs, fs], axis=1)
    at[2, 0] = (10.0, 0.25)
    arb = np.zeros((2, 3))
    values = [*rng.uniform(-20, 130, 500), *xs, -1e9, 1e9, 29.999999, 30.000001]
    for h in values:
        v = np.zeros(8)
        v[0], v[2] = h, rng.uniform(0, 20)
        kernels.priority_factors(index, at, v, arb)
        assert arb[0, 0] == np.interp(h, xs, fs), h
        assert arb[0, 1] == 1.0 and arb[0, 2] == 0.25  # one breakpoint: a constant
