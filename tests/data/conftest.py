"""Fixtures of the data tests: the two SUMMIT networks the map-encoding tests read, parsed once per
session (the lane vectors and lane nodes are cached per graph object, so they are built once too)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.data._nets import NETS
from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.data.maps.sumo import read_sumo_net


@pytest.fixture(scope="session")
def handed_graphs(summit_maps: dict[str, Path]) -> dict[str, LaneGraph]:
    """beijing (right-hand) and chandni_chowk (left-hand) as `LaneGraph`s, by name."""
    return {name: read_sumo_net(summit_maps[name]) for name in NETS}
