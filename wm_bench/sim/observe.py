"""The release's observation model: which agents the ego sees at a frame.

Data collection records it, planners plan on it and the episode loop logs it; it is a property of
the simulated world (who is near the ego), so it lives with the simulator.
"""

from __future__ import annotations

import numpy as np


def observed_set(x: np.ndarray, y: np.ndarray, ego_row: int, radius: float = 50.0, max_agents: int = 20) -> np.ndarray:
    """The release's observation model for one frame.

    Args:
        x, y: [M] float64 positions of the agents of the frame (the ego included).
    Returns:
        [M] bool: the `max_agents` agents nearest the ego within `radius` (centre distance, ties to
        the lower row); the ego itself is not in its set.
    """
    return observed_ranked(x, y, ego_row, radius, max_agents)[0]


def observed_ranked(x: np.ndarray, y: np.ndarray, ego_row: int, radius: float, max_agents: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The ego's observed set: ([M] bool, [M] int16 rank by distance, -1 outside); the
    `max_agents` agents nearest the ego within `radius` m (ties to the lower row), the ego excluded."""
    d2 = (x - x[ego_row]) ** 2 + (y - y[ego_row]) ** 2
    d2[ego_row] = np.inf
    rows = np.flatnonzero(d2 <= radius * radius)
    rows = rows[np.lexsort((rows, d2[rows]))[:max_agents]]
    seen = np.zeros(x.shape[0], bool)
    seen[rows] = True
    rank = np.full(x.shape[0], -1, np.int16)
    rank[rows] = np.arange(rows.size, dtype=np.int16)
    return seen, rank
