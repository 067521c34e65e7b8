"""The order the views are flown in: a short closed tour from the launch point (nearest neighbour, then 2-opt) for
policies whose views do not depend on the order; the policy's own order otherwise."""

from __future__ import annotations

import numpy as np

# Baselines whose views do not depend on what was seen (their order can change); the learned policy and greedy choose
# each view from the history, so their order is kept.
ORDER_FREE = ("random", "random_hemisphere", "uniform_hemisphere")
BLOCKED = 1e9  # the cost of a leg that comes closer to the building than allowed


def tour_cost(cost: np.ndarray, tour: np.ndarray) -> float:
    """Cost of the closed tour ``tour`` (node indices, starting at 0) over the matrix ``cost`` [K, K]."""
    t = np.asarray(tour)
    return float(cost[t, np.roll(t, -1)].sum())


def nearest_neighbour(cost: np.ndarray) -> np.ndarray:
    """A closed tour from node 0, always to the cheapest unvisited node."""
    k = len(cost)
    tour, left = [0], set(range(1, k))
    while left:
        rest = np.fromiter(left, np.int64)
        nxt = int(rest[np.argmin(cost[tour[-1], rest])])
        tour.append(nxt)
        left.remove(nxt)
    return np.asarray(tour, np.int64)


def two_opt(cost: np.ndarray, tour: np.ndarray, max_passes: int = 50) -> np.ndarray:
    """Improve a closed tour (node 0 stays first) by reversing segments while that shortens it; ``cost``
    symmetric."""
    t = np.asarray(tour, np.int64).copy()
    k = len(t)
    for _ in range(max_passes):
        improved = False
        for i in range(1, k - 1):
            a, b = t[i - 1], t[i]
            c, d = t[i:], np.roll(t, -1)[i:]  # the edges (t[j], t[j + 1]) for j >= i, closing back to node 0
            gain = cost[a, b] + cost[c, d] - cost[a, c] - cost[b, d]
            j = int(np.argmax(gain[1:])) + 1 if len(gain) > 1 else 0
            if j and gain[j] > 1e-9:
                t[i:i + j + 1] = t[i:i + j + 1][::-1]
                improved = True
        if not improved:
            break
    return t


def shortest_tour(cost: np.ndarray) -> np.ndarray:
    """Nearest neighbour + 2-opt over ``cost`` [K, K] (node 0: the launch point); returns the tour from node 0."""
    return two_opt(cost, nearest_neighbour(cost))
