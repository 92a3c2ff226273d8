"""The walls of gymnasium-robotics' mazes as boxes, and the geodesic goal distance around them.

``PointMaze_*`` and ``AntMaze_*`` goals are ``(x, y)`` positions in a maze
whose walls make the straight-line distance misleading: two goals on either
side of a wall are close in Euclidean terms and far for the agent. The maze's
own map (``maze_map``, 1 for a wall cell) gives the wall boxes; a
:class:`~torchrl_hgg.distances.GridGeodesicDistance` on the free cells is the
shortest-path distance HGG's goal term can use instead (as ``distance=graph``
does around the paper's obstacle).
"""

from __future__ import annotations

import math

import torch

from torchrl_hgg.distances import GridGeodesicDistance

# PointMaze's ball has radius 0.1 in a maze of cells of size 1: the distance keeps
# goals that far from the walls, scaled with the maze's cell size.
WALL_MARGIN_PER_CELL = 0.1
# All-pairs shortest paths over the grid take seconds up to about this many points (free
# or not; measured: PointMaze_UMaze at 0.1, 2,601 points, 3.4 s; PointMaze_Medium at 0.1,
# 6,561 points, 67 s).
MAX_GRID_POINTS = 4_000


def maze_of(env):
    """The gymnasium-robotics ``Maze`` object of an (unwrapped) maze env, or ``None``."""
    maze = getattr(getattr(env, "unwrapped", env), "maze", None)
    return maze if hasattr(maze, "maze_map") and hasattr(maze, "maze_size_scaling") else None


def maze_layout(maze) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(low, high, walls)``: the maze's ``(x, y)`` extent and its wall cells as ``[m, 2, 2]`` boxes.

    Cell ``(row, col)`` is centred at ``x = (col + 0.5) s - x_c``,
    ``y = y_c - (row + 0.5) s`` (gymnasium-robotics' ``cell_rowcol_to_xy``),
    ``s`` the cell size.

    Examples:
        >>> class UMaze:  # the layout of PointMaze_UMaze-v3
        ...     maze_map = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 0, 1],
        ...                 [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]
        ...     maze_size_scaling, x_map_center, y_map_center = 1.0, 2.5, 2.5
        >>> low, high, walls = maze_layout(UMaze())
        >>> low.tolist(), high.tolist(), walls.shape
        ([-2.5, -2.5], [2.5, 2.5], torch.Size([18, 2, 2]))
        >>> walls[0].tolist()  # the top-left cell
        [[-2.5, 1.5], [-1.5, 2.5]]
    """
    rows = [list(row) for row in maze.maze_map]
    if not rows or len({len(row) for row in rows}) != 1:
        raise ValueError(f"maze_map must be a rectangular grid of cells, got {maze.maze_map!r}.")
    # Cells may hold goal/reset markers ("g", "r", "c"): only 1 is a wall.
    walled = torch.tensor([[cell == 1 for cell in row] for row in rows])
    size = float(maze.maze_size_scaling)
    centre = torch.tensor([float(maze.x_map_center), float(maze.y_map_center)])
    rows, cols = torch.nonzero(walled, as_tuple=True)
    x = (cols + 0.5) * size - centre[0]
    y = centre[1] - (rows + 0.5) * size
    middle = torch.stack([x, y], -1)
    walls = torch.stack([middle - size / 2, middle + size / 2], 1)
    return -centre, centre.clone(), walls


def check_maze_spacing(maze, spacing: float) -> None:
    """Refuses a grid too fine for all-pairs shortest paths (their table grows with its square)."""
    low, high, _ = maze_layout(maze)
    points = int(((high - low) / spacing + 1).prod())
    if points > MAX_GRID_POINTS:
        # The grid is (extent / spacing + 1) points per axis.
        least = float((high - low).max()) / (MAX_GRID_POINTS ** (1 / len(low)) - 1)
        raise ValueError(
            f"graph_spacing={spacing} puts {points:,} grid points on this maze (at most "
            f"{MAX_GRID_POINTS:,}): use a spacing of at least {math.ceil(least * 100) / 100:g}."
        )


def maze_distance(env, *, spacing: float, stencil: int = 1) -> GridGeodesicDistance:
    """The shortest-path distance between ``(x, y)`` goals around the maze's walls.

    Grid points every ``spacing`` (in maze units) on the free cells, kept
    ``WALL_MARGIN_PER_CELL`` cell sizes from the walls.

    Examples:
        >>> import gymnasium as gym, gymnasium_robotics
        >>> gym.register_envs(gymnasium_robotics)
        >>> d = maze_distance(gym.make("PointMaze_UMaze-v3"), spacing=0.25)
        >>> a, b = torch.tensor([-1.0, 1.0]), torch.tensor([-1.0, -1.0])  # the U's two ends
        >>> round(float(torch.dist(a, b)), 1), bool(d(a, b) > 4.0)  # 2 apart, 4+ around the wall
        (2.0, True)
    """
    maze = maze_of(env)
    if maze is None:
        raise ValueError(
            f"{type(getattr(env, 'unwrapped', env)).__name__} has no maze map "
            "(a gymnasium-robotics PointMaze / AntMaze env has one): the graph distance "
            "follows its walls."
        )
    check_maze_spacing(maze, spacing)
    low, high, walls = maze_layout(maze)
    size = float(maze.maze_size_scaling)
    return GridGeodesicDistance(
        low, high, walls, spacing=spacing, inflation=WALL_MARGIN_PER_CELL * size, stencil=stencil
    )
