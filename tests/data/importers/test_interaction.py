"""INTERACTION-format tracks into a store: counts, units, roles, errors, and a closed loop from them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wm_bench.data.store import ScenarioStore
from wm_bench.data.types import Category, ObjectType
from wm_bench.errors import SchemaError, ValidationError

pytest.importorskip("lanelet2")
from wm_bench.data.importers.interaction import import_interaction, read_interaction_tracks  # noqa: E402


@pytest.fixture(scope="module")
def sample(realdata: Path) -> Path:
    return realdata / "interaction_format_sample"


def test_the_sample_imports_with_its_counts_and_units(sample: Path, tmp_path: Path) -> None:
    s = import_interaction([sample / "vehicle_tracks_000.csv"], sample / "TestScenarioForScripts.osm", tmp_path)
    assert s.track_ids.tolist() == ["v1", "v2"] and s.valid.sum(axis=1).tolist() == [100, 70]  # 170 rows
    assert s.frame_dt == pytest.approx(0.1) and s.obs_len == 10 and s.x.shape == (2, 100)
    assert s.object_type.tolist() == [ObjectType.VEHICLE] * 2
    assert s.category.tolist() == [Category.EGO, Category.UNSCORED]  # v2 enters late: no focal agent
    v = s.valid[0]
    np.testing.assert_allclose(np.diff(s.x[0][v]) / s.frame_dt, s.vx[0][v][1:])  # m and m/s agree
    assert s.length[0, 0] == 4.0 and s.width[0, 0] == 1.8 and s.heading[0, 0] == 0.0
    assert s.timestamps_ns[0] == 100_000_000 and np.all(np.diff(s.timestamps_ns) == 100_000_000)
    store = ScenarioStore(tmp_path)
    assert store.verify() == [] and store.map_ids() == ["TestScenarioForScripts"]
    again = store.load(s.scenario_id)
    np.testing.assert_array_equal(again.x, s.x)
    graph = store.map("TestScenarioForScripts")  # tracks lie on the map's lanes (same frame and units)
    lane_y = sorted(graph.lane_points(i)[:, 1].mean() for i in range(graph.num_lanes))
    assert abs(s.y[0, 0] - lane_y[0]) < 0.1


def test_bad_files_are_named(sample: Path, tmp_path: Path) -> None:
    lines = (sample / "vehicle_tracks_000.csv").read_text().splitlines()
    bad = tmp_path / "vehicle_tracks_001.csv"
    bad.write_text("\n".join(lines[:5] + [lines[5].replace(",500,", ",550,")] + lines[6:]) + "\n")
    with pytest.raises(ValidationError, match=r"timestamp_ms 550.*row 4|row 4.*timestamp_ms"):
        read_interaction_tracks([bad], "m")
    bad.write_text("\n".join([lines[0]] + [lines[1].replace(",car,", ",tram,")]) + "\n")
    with pytest.raises(ValidationError, match="agent_type 'tram'"):
        read_interaction_tracks([bad], "m")
    bad.write_text("track_id,frame_id,x\n1,1,0\n")
    with pytest.raises(SchemaError, match="missing columns"):
        read_interaction_tracks([bad], "m")
    with pytest.raises(ValueError, match="ego_track 'v9'"):
        read_interaction_tracks([sample / "vehicle_tracks_000.csv"], "m", ego_track="v9")


def test_a_closed_loop_starts_from_the_imported_tracks(sample: Path, tmp_path: Path) -> None:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from wm_bench.closedloop.runner import register_resolvers, run_closed_loop, run_config
    from wm_bench.conf import CONF_DIR

    register_resolvers()
    import_interaction([sample / "vehicle_tracks_000.csv"], sample / "TestScenarioForScripts.osm", tmp_path / "s")
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("closedloop", overrides=["planner=rvo", "model=cv", "ckpt=null", "split=val"])
    summary = run_closed_loop(run_config(OmegaConf.to_container(cfg, resolve=True)), tmp_path / "s", tmp_path / "cl",
                              progress=False)
    assert summary["finished"] == 1 and summary["failed"] == [] and summary["init"] == {"tracks": 1}
