"""`python -m wm_bench.report.stats`: the CLI writes stats.json and the PNGs, and prints the table."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from wm_bench.data.maps.builtin import builtin_maps
from wm_bench.data.store import StoreWriter
from wm_bench.data.synthetic import synthetic_scenarios
from wm_bench.errors import DataError
from wm_bench.report.stats import PLOTS, format_table, main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def store_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("stats") / "store"
    w = StoreWriter(root)
    scen = []
    for k, g in enumerate(builtin_maps().values()):
        w.write_map(g)
        scen += synthetic_scenarios(g, 2, rng_seed=k, T=20, obs_len=8)
    w.write_shard("syn", scen)
    return root


def _check_outputs(folder, num_scenarios):
    names = sorted(p.name for p in folder.iterdir())
    assert names == sorted(["stats.json", *PLOTS])  # no temporary files left behind
    for name in PLOTS:
        data = (folder / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000
    stats = json.loads((folder / "stats.json").read_text())
    assert stats["num_scenarios"] == num_scenarios
    return stats


def test_cli_writes_json_and_pngs(store_root, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "wm_bench.report.stats", str(store_root), "--out", str(out),
                           "--no-progress"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    stats = _check_outputs(out, 6)
    assert set(stats["per_map"]) == set(builtin_maps())
    assert set(stats["overall"]["types"]) == {"ego", "vehicle", "pedestrian"}
    for block in ("map builtin_4way", "map builtin_straight", "all maps"):
        assert block in proc.stdout
    assert "vehicle" in proc.stdout and str(out.resolve()) in proc.stdout


def test_default_out_is_inside_the_store(store_root, capsys):
    assert main([str(store_root), "--split", "train", "--no-progress"]) == 0
    _check_outputs(store_root / "stats", 6)
    assert "ego" in capsys.readouterr().out


def test_table_marks_undefined_rates():
    stats = {"store": "s", "split": None, "num_scenarios": 1, "margin_m": 0.5, "maps_missing": ["m"],
             "per_map": {}, "overall": {"num_scenarios": 1, "scenario_exo_collision_rate": 0.0, "types": {
                 "ego": {"agents": 1, "agents_per_scenario": {"mean": 1.0},
                         "speed_mps": {"mean": 3.0, "p50": 3.0, "p95": 3.5},
                         "accel_mps2": {"mean": None, "p50": None, "p95": None},
                         "exo_collision_agent_rate": None, "offroad": None}}}}
    table = format_table(stats)
    row = next(line for line in table.splitlines() if line.startswith("ego"))
    assert row.split() == ["ego", "1", "1.0", "3.00", "3.00", "3.50"] + ["-"] * 8
    assert "(off-road skipped): m" in table


def test_not_a_store(tmp_path):
    with pytest.raises(DataError, match="not a wm_bench store"):
        main([str(tmp_path), "--no-progress"])
