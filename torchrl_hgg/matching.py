"""Exact minimum-cost bipartite matching, as HGG solves it (min-cost flow).

HGG (Ren et al., NeurIPS 2019, Sec. 3.2 and Alg. 1) assigns each of its K
target tasks a distinct trajectory of the pool by a minimum-cost flow; the same
assignment problem gives the Wasserstein-1 distance between two equal-size
empirical task sets (Theorem 1, appendix A).
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import torch

from torchrl_hgg.distances import euclidean_distance

_SOURCE = "source"
_SINK = "sink"


def _as_cost_array(cost, capacity=None) -> np.ndarray:
    if isinstance(cost, torch.Tensor):
        array = cost.detach().cpu().to(torch.float64).numpy()
    else:
        try:
            array = np.asarray(cost, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"cost must be a numeric [K, N] matrix, got {cost!r}.") from err
    if array.ndim != 2:
        raise ValueError(f"cost must be a 2-D [K, N] matrix, got shape {tuple(array.shape)}.")
    rows, cols = array.shape
    if rows == 0 or cols == 0:
        raise ValueError(f"cost is empty (shape {tuple(array.shape)}); it needs K >= 1 rows.")
    if capacity is None and rows > cols:
        raise ValueError(
            f"cost has more rows than columns (K={rows} > N={cols}): no row-to-distinct-column "
            "assignment exists."
        )
    bad = ~np.isfinite(array)
    if bad.any():
        n_nan = int(np.isnan(array).sum())
        raise ValueError(
            f"cost contains {n_nan} NaN and {int(bad.sum()) - n_nan} infinite entries; "
            "all costs must be finite."
        )
    return array


def _as_capacity(capacity, rows: int, cols: int) -> np.ndarray:
    if isinstance(capacity, torch.Tensor):
        capacity = capacity.detach().cpu().numpy()
    capacity = np.asarray(capacity)
    if capacity.shape != (cols,) or not np.issubdtype(capacity.dtype, np.integer):
        raise ValueError(
            f"capacity must be an integer vector of shape [N={cols}], got shape "
            f"{capacity.shape} and dtype {capacity.dtype}."
        )
    if (capacity < 1).any():
        raise ValueError(f"capacity must be >= 1 everywhere, got minimum {capacity.min()}.")
    if capacity.sum() < rows:
        raise ValueError(
            f"the columns' total capacity {capacity.sum()} is below K={rows} rows: no "
            "assignment exists."
        )
    return capacity.astype(np.int64)


def _exact_integer_weights(values: np.ndarray) -> list[int]:
    """Map finite float64 values to Python ints by one common power-of-two scale, exactly."""
    mantissa, exponent = np.frexp(values)
    # |mantissa| lies in [0.5, 1) with at most 53 significant bits, so this is an exact integer.
    significand = np.ldexp(mantissa, 53).astype(np.int64)
    exponent = exponent.astype(np.int64) - 53
    nonzero = significand != 0
    if not nonzero.any():
        return [0] * values.size
    # Dropping trailing zero bits keeps the common scale, hence the integers, as small as possible.
    lowest_bit = np.where(nonzero, significand & -significand, 1)
    trailing = np.round(np.log2(lowest_bit.astype(np.float64))).astype(np.int64)
    significand = significand >> trailing
    exponent = exponent + trailing
    shift = np.where(nonzero, exponent - exponent[nonzero].min(), 0)
    return [m << s for m, s in zip(significand.tolist(), shift.tolist(), strict=True)]


def _candidate_edges(array: np.ndarray, capacity: np.ndarray | None):
    """Each row's cheapest columns holding K units of capacity: (rows, columns) of the edges."""
    rows, cols = array.shape
    if capacity is None:
        keep = min(rows, cols)
        if keep == cols:
            columns = np.broadcast_to(np.arange(cols), (rows, cols))
        else:
            columns = np.argpartition(array, keep - 1, axis=1)[:, :keep]
        return np.repeat(np.arange(rows), keep), columns.ravel()
    order = np.argsort(array, axis=1, kind="stable")
    units_before = np.cumsum(capacity[order], axis=1) - capacity[order]
    inside = units_before < rows
    return np.nonzero(inside)[0], order[inside]


def _bound_pruned_edges(edge_rows, edge_cols, weights, order, capacity):
    """Drop the edges that no optimal assignment can use, by a greedy bound in exact integers."""
    row_min = {}
    for i, w in zip(edge_rows, weights, strict=True):
        row_min[i] = min(w, row_min.get(i, w))
    lower = sum(row_min.values())
    used_rows, free, upper = set(), {}, 0
    for e in order.tolist():
        i, j = edge_rows[e], edge_cols[e]
        if i not in used_rows and free.get(j, capacity(j)) > 0:
            used_rows.add(i)
            free[j] = free.get(j, capacity(j)) - 1
            upper += weights[e]
    slack = upper - lower
    return [
        (i, j, w)
        for i, j, w in zip(edge_rows, edge_cols, weights, strict=True)
        if w - row_min[i] <= slack
    ]


def bipartite_matching(cost, *, capacity=None) -> torch.Tensor:
    """Assign each row of a cost matrix a distinct column, minimising the total cost.

    This is the matching step of HGG (Ren et al., 2019, Alg. 1): rows are the K
    target tasks, columns the N pool trajectories. It is solved exactly as a
    networkx minimum-cost flow (network simplex) on
    ``source -> row (capacity 1) -> column (capacity 1, weight cost) -> sink``
    with a flow of K. With ``capacity``, column ``j`` may take up to
    ``capacity[j]`` rows (its edge to the sink has that capacity): the same
    problem as repeating column ``j`` that many times, without the copies.

    Three facts make this fast and exact (shown for unit capacities; with
    ``capacity``, read "K columns" as "columns holding K units of capacity").

    *Pruning (exact).* Let ``C_i`` be any K columns of row ``i`` such that no
    column outside ``C_i`` is cheaper than a column inside it (its K cheapest,
    ties broken arbitrarily). Then some optimal assignment matches every row
    inside its ``C_i``. Proof: take an optimal assignment with the fewest rows
    matched outside their ``C_i``, and suppose row ``i`` is matched to
    ``j`` not in ``C_i``. The other K - 1 rows occupy at most K - 1 columns, so
    some ``j'`` in ``C_i`` is free; moving row ``i`` to ``j'`` keeps the
    columns distinct and changes the total by ``cost[i, j'] - cost[i, j] <= 0``,
    so the new assignment is still optimal with one row fewer outside, a
    contradiction. Since every assignment of the pruned graph is one of the full
    graph, both optima are equal; the flow is feasible because any r rows reach
    at least K >= r columns (Hall's condition). The graph shrinks from K*N to at
    most K*K row-column edges.

    *Bound pruning (exact).* A greedy pass over the kept edges, cheapest first,
    gives a feasible assignment of total ``U`` (a row never finds all K of its
    columns taken, since the others hold at most K - 1). Every assignment costs
    at least ``LB = sum_i min_j cost[i, j]``, and one that uses edge ``(i, j)``
    at least ``LB + cost[i, j] - min_j' cost[i, j']``; edges where this exceeds
    ``U`` belong to no optimal assignment and are dropped (the greedy edges
    always stay, so the graph stays feasible). Both prunings keep every optimal
    assignment that uses only the K cheapest columns of each row, so their
    combination is exact too.

    *Integer weights (exact).* Network simplex is only reliable on integer
    weights. Every finite float64 is ``m * 2**e`` with integer ``m``; with
    ``e0`` the smallest such ``e`` over the kept costs, ``cost * 2**-e0`` are
    integers, computed without rounding and passed as Python ints, on which
    network simplex does exact arbitrary-precision arithmetic. The total of any
    assignment is then exactly ``2**-e0`` times its real-valued total, so the
    returned assignment minimises the exact sum of the given costs: no rounding
    can lose the optimum, however close two totals are or however large the
    magnitudes.

    Args:
        cost (torch.Tensor or array-like): finite costs of shape ``[K, N]``
            with ``1 <= K <= N`` (or ``K <= capacity.sum()``).

    Keyword Args:
        capacity (torch.Tensor or array-like, optional): integers ``>= 1`` of
            shape ``[N]``, how many rows each column may take. Defaults to
            ``None``: one row per column.

    Returns:
        a ``torch.long`` tensor of shape ``[K]``: the column matched to each row
        (distinct without ``capacity``), on the device of ``cost`` if it is a
        tensor, else on CPU.

    Raises:
        ValueError: if ``cost`` is not a 2-D matrix, is empty, has more rows
            than columns (than total capacity), or holds NaN or infinite values,
            or if ``capacity`` is not a positive integer vector of length N.

    Examples:
        >>> cost = torch.tensor([[1.0, 2.0, 0.0], [0.0, 5.0, 0.5]])
        >>> bipartite_matching(cost)
        tensor([2, 0])
        >>> bipartite_matching([[1.0, 1.0]])  # ties: any optimum
        tensor([0])
        >>> bipartite_matching([[0.0, 1.0], [0.0, 3.0], [0.0, 2.0]], capacity=[2, 5])
        tensor([1, 0, 0])
    """
    array = _as_cost_array(cost, capacity)
    rows, cols = array.shape
    if capacity is not None:
        capacity = _as_capacity(capacity, rows, cols)
    edge_rows, edge_cols = _candidate_edges(array, capacity)
    values = array[edge_rows, edge_cols]
    weights = _exact_integer_weights(values)
    capacity_of = (lambda j: 1) if capacity is None else (lambda j: int(capacity[j]))
    edges = _bound_pruned_edges(
        edge_rows.tolist(),
        edge_cols.tolist(),
        weights,
        np.argsort(values, kind="stable"),
        capacity_of,
    )
    graph = nx.DiGraph()
    graph.add_node(_SOURCE, demand=-rows)
    graph.add_node(_SINK, demand=rows)
    # Rows are ints 0..K-1 and columns ints K..K+N-1, so both share one hashable namespace.
    graph.add_edges_from((_SOURCE, i, {"capacity": 1}) for i in range(rows))
    graph.add_edges_from((i, rows + j, {"capacity": 1, "weight": w}) for i, j, w in edges)
    graph.add_edges_from(
        (rows + j, _SINK, {"capacity": capacity_of(j)}) for j in {j for _, j, _ in edges}
    )
    _, flow = nx.network_simplex(graph)
    matched = [next(v for v, f in flow[i].items() if f) - rows for i in range(rows)]
    device = cost.device if isinstance(cost, torch.Tensor) else None
    return torch.tensor(matched, dtype=torch.long, device=device)


def assignment_distance(cost) -> float:
    """Mean cost of the optimal one-to-one assignment of a square cost matrix.

    Between two uniform empirical distributions of the same size n, an optimal
    transport plan can be taken to be a permutation (Birkhoff-von Neumann), so
    their Wasserstein-1 distance under the ground cost ``cost[i, j]`` is this
    value: the quantity that Theorem 1 of HGG (Ren et al., 2019) bounds the
    value loss with.

    Args:
        cost (torch.Tensor or array-like): ground costs of shape ``[n, n]``.

    Returns:
        the optimal mean cost, as a Python float (an exactly rounded sum).

    Examples:
        >>> assignment_distance([[0.0, 2.0], [2.0, 1.0]])
        0.5
    """
    array = _as_cost_array(cost)
    if array.shape[0] != array.shape[1]:
        raise ValueError(
            f"assignment_distance needs two sets of equal size, got cost shape {array.shape}."
        )
    matched = bipartite_matching(array).numpy()
    return math.fsum(array[np.arange(array.shape[0]), matched]) / array.shape[0]


def task_set_distance(
    initial_goal_a: torch.Tensor,
    goal_a: torch.Tensor,
    initial_goal_b: torch.Tensor,
    goal_b: torch.Tensor,
    *,
    c: float = 3.0,
    distance=euclidean_distance,
) -> float:
    """Wasserstein-1 distance between two equal-size empirical task sets (HGG, Theorem 1).

    A task is a pair (initial achieved goal ``m(s0)``, goal ``g``); the ground
    distance is ``c * d(m(s0), m(s0')) + d(g, g')`` (Ren et al., 2019, Eq. 4).

    Args:
        initial_goal_a (torch.Tensor): ``m(s0)`` of the first set, ``[n, goal_dim]``.
        goal_a (torch.Tensor): goals of the first set, ``[n, goal_dim]``.
        initial_goal_b (torch.Tensor): ``m(s0)`` of the second set, ``[n, goal_dim]``.
        goal_b (torch.Tensor): goals of the second set, ``[n, goal_dim]``.
        c (float, optional): weight of the initial-state term. Defaults to ``3.0``.
        distance (callable, optional): broadcasting goal distance. Defaults to
            :func:`~torchrl_hgg.distances.euclidean_distance`.

    Examples:
        >>> zeros, ones = torch.zeros(2, 2), torch.ones(2, 2)
        >>> round(task_set_distance(zeros, zeros, zeros, ones, c=3.0), 4)
        1.4142
    """
    if not c >= 0:
        raise ValueError(f"c must be >= 0, got {c!r}.")
    cost = c * distance(initial_goal_a[:, None], initial_goal_b[None]) + distance(
        goal_a[:, None], goal_b[None]
    )
    return assignment_distance(cost)
