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
