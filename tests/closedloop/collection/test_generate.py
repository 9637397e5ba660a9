"""Generation runs: same bytes on every executor, resumption, the store's content, the CLI."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tests._ray import ray_cluster  # noqa: F401 - session fixture
from wm_bench.closedloop.collection.generate import GenerateConfig, ShardResult, ShardTask, generate, locate_map, run_shard
from wm_bench.data.store import ScenarioStore
from wm_bench.data.types import Category
from wm_bench.exec import make_executor
from wm_bench.conf import CONF_DIR

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def tiny() -> GenerateConfig:
    """conf/data/tiny.yaml as `generate.py data=tiny` composes it."""
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("generate", overrides=["data=tiny"])
    return GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True))


def digest(root: Path) -> dict[str, str]:
    """sha256 of every file of a store (the lock file is empty and irrelevant; index/ holds caches
    that readers write when they open the store)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != ".manifest.lock" and p.relative_to(root).parts[0] != "index"}


@pytest.fixture(scope="module")
def reference(tiny: GenerateConfig, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny store generated in this process, no workers."""
    root = tmp_path_factory.mktemp("ref") / "tiny"
    summary = generate(tiny, root, progress=False)
    assert summary.written == tiny.num_shards and summary.remaining == 0
    return root


def test_store_content(tiny: GenerateConfig, reference: Path) -> None:
    store = ScenarioStore(reference)
    assert store.verify() == []
    assert store.map_ids() == sorted(tiny.maps)
    assert 20 <= len(store) <= 120
    assert set(store.splits()) <= {"train", "val", "test"}
    manifest = json.loads((reference / "manifest.json").read_text())
    assert sorted(manifest["shards"]) == [f"tiny-{i:05d}" for i in range(tiny.num_shards)]
    ids = store.scenario_ids()
    sid = ids[len(ids) // 2]
    s, st = store.load(sid), store.sim_state(sid)
    assert s.category[0] == Category.EGO and st is not None and st.frame == s.obs_len - 1
    # Episodes keep their split across all their windows.
    by_episode: dict[str, set[str]] = {}
    for i in ids:
        by_episode.setdefault(i.rsplit("-", 1)[0], set()).add(store.split_of(i))
    assert all(len(v) == 1 for v in by_episode.values())


def test_same_bytes_with_local_and_ray_workers(tiny: GenerateConfig, reference: Path, tmp_path: Path,
                                               ray_cluster) -> None:  # noqa: F811
    want = digest(reference)
    assert any(k.endswith("tracks.parquet") for k in want)
    for kind in ("local", "ray"):
        with make_executor(kind, 2) as ex:
            generate(tiny, tmp_path / kind, ex, progress=False)
        assert digest(tmp_path / kind) == want, kind


def test_resume_after_an_interruption_gives_the_same_bytes(tiny: GenerateConfig, reference: Path,
                                                           tmp_path: Path) -> None:
    root = tmp_path / "tiny"
    first = generate(tiny, root, max_shards=1, progress=False)
    assert (first.written, first.remaining) == (1, tiny.num_shards - 1)

    def stop(res: ShardResult) -> None:
        raise KeyboardInterrupt("killed")

    with pytest.raises(KeyboardInterrupt):
        generate(tiny, root, on_shard=stop, progress=False)
    rest = generate(tiny, root, progress=False)
    assert rest.skipped == 2 and rest.written == tiny.num_shards - 2
    assert digest(root) == digest(reference)
    again = generate(tiny, root, progress=False)
    assert again.written == 0 and again.skipped == tiny.num_shards


def test_continuing_with_another_config_is_refused(tiny: GenerateConfig, reference: Path, tmp_path: Path) -> None:
    root = tmp_path / "tiny"
    generate(tiny, root, max_shards=1, progress=False)
    other = dataclasses.replace(tiny, collect=dataclasses.replace(tiny.collect, run_seed=1))
    with pytest.raises(ValueError, match=r"another config \(differs in \['collect'\]\)"):
        generate(other, root, progress=False)
    fewer_cars = dataclasses.replace(tiny, sim={"num_cars": 3})
    with pytest.raises(ValueError, match=r"differs in \['sim', 'sim_params_sha256'\].*conf/sim"):
        generate(fewer_cars, root, progress=False)


def test_a_store_grows_to_the_bytes_of_the_larger_store(tiny: GenerateConfig, tmp_path: Path) -> None:
    # sizes that leave the old last shard partial, so growing must rewrite it
    per = tiny.episodes_per_shard
    small = dataclasses.replace(tiny, num_episodes=per + 1)
    large = dataclasses.replace(small, num_episodes=2 * per + 1)
    fresh = tmp_path / "fresh"
    generate(large, fresh, progress=False)
    root = tmp_path / "grown"
    generate(small, root, progress=False)
    ScenarioStore(root)  # a reader's saved index must not get in the way
    before = digest(root)
    grown = generate(large, root, progress=False)
    assert grown.written == large.num_shards - 1  # the partial shard again, and the new ones
    assert digest(root) == digest(fresh)
    assert before["shards/tiny-00000/tracks.parquet"] == digest(fresh)["shards/tiny-00000/tracks.parquet"]
    assert ScenarioStore(root).verify() == []
    with pytest.raises(ValueError, match=r"grows but does not shrink \(it has 7 episodes\)".replace("7", str(2 * per + 1))):
        generate(small, root, progress=False)
    other = dataclasses.replace(large, num_episodes=3 * per, collect=dataclasses.replace(large.collect, run_seed=5))
    with pytest.raises(ValueError, match=r"differs in \['collect', 'num_episodes'\]"):
        generate(other, root, progress=False)


def test_a_key_added_to_the_config_later_reads_as_its_default(tiny: GenerateConfig, tmp_path: Path) -> None:
    import json

    root = tmp_path / "tiny"
    generate(tiny, root, max_shards=1, progress=False)
    recorded = json.loads((root / "generation.json").read_text())
    del recorded["collect"]["ego_planner"]  # as a store written before the key existed
    (root / "generation.json").write_text(json.dumps(recorded))
    generate(tiny, root, max_shards=1, progress=False)  # accepted: the absent key is the default


def shard_and_modules(task: ShardTask) -> tuple[ShardResult, list[str]]:
    """Run a shard in a worker and say which heavy modules the worker has imported."""
    res = run_shard(task)
    return res, sorted(m for m in ("torch", "lightning", "pytorch_lightning") if m in sys.modules)


def test_workers_never_import_torch(tiny: GenerateConfig, tmp_path: Path) -> None:
    root = tmp_path / "tiny"
    generate(tiny, root, max_shards=0, progress=False)  # maps and config only
    task = ShardTask(tiny, str(root), 0, tuple(tiny.maps))
    with make_executor("local", 1) as ex:
        (res, heavy), = ex.map(shard_and_modules, [task])
    assert res.scenarios > 0 and not res.skipped and heavy == []


def test_episodes_without_windows_make_empty_shards(tiny: GenerateConfig, tmp_path: Path) -> None:
    short = dataclasses.replace(tiny, num_episodes=2, episodes_per_shard=1,
                                collect=dataclasses.replace(tiny.collect, episode_s=9.0))  # 31 frames < 50
    first = generate(short, tmp_path / "s", progress=False)
    assert (first.written, first.scenarios_written) == (2, 0)
    again = generate(short, tmp_path / "s", progress=False)
    assert again.skipped == 2 and again.written == 0
    store = ScenarioStore(tmp_path / "s")
    assert len(store) == 0 and len(store.shard_names()) == 2 and store.verify() == []


def test_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown generation keys"):
        GenerateConfig.from_dict({"name": "x", "episodes": 3})
    with pytest.raises(FileNotFoundError, match="nowhere_city"):
        generate(GenerateConfig.from_dict({"name": "x", "maps": ["nowhere_city"]}), tmp_path / "x")
    with pytest.raises(ValueError, match="frame_dt 0.25 s is not a whole multiple"):
        generate(GenerateConfig.from_dict({"name": "x", "frame_dt": 0.25}), tmp_path / "x")
    assert not (tmp_path / "x").exists()  # nothing written


def test_maps_by_name_path_or_folder(realdata: Path, tmp_path: Path) -> None:
    summit = realdata / "summit_maps"
    assert locate_map("builtin_4way", ()) == ("builtin_4way", None)
    assert locate_map(str(summit / "beijing.net.xml"), ()) == ("beijing", summit / "beijing.net.xml")
    assert locate_map("chandni_chowk", (str(summit),)) == ("chandni_chowk", summit / "chandni_chowk.net.xml")
    assert locate_map("magic", (str(summit),)) == ("magic", summit / "magic.net.xml")  # left-hand traffic
    with pytest.raises(FileNotFoundError, match="atlantis"):
        locate_map("atlantis", (str(summit),))
    # The alignment preset finds its maps relative to the repository from any working directory.
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("generate", overrides=["data=alignment_10hz"])
    gen = GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True))
    four = ("beijing", "chandni_chowk", "magic", "shi_men_er_lu")  # the release's maps (protocol 1.3)
    assert gen.collect.frame_dt == 0.1 and gen.maps == four
    assert [locate_map(m, gen.map_dirs)[1] for m in gen.maps] == [summit / f"{m}.net.xml" for m in four]


def test_episodes_draw_their_map_uniformly_over_the_four() -> None:
    # collect_episode's first draw from the episode's generator picks the map: over 2,000 episodes of
    # the alignment preset each of the four maps gets 500 +- 4 standard deviations (about 78).
    from wm_bench.closedloop.collection.collect import episode_rng

    counts = np.bincount([int(episode_rng(0, e).integers(4)) for e in range(2000)], minlength=4)
    assert counts.sum() == 2000 and (np.abs(counts - 500) < 78).all(), counts


def test_cli_end_to_end(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "generate.py", "data=tiny", f"data_root={tmp_path}", "data.num_episodes=2",
         "exec.workers=1", "progress=false", f"hydra.run.dir={tmp_path / 'hydra'}"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"store: {tmp_path / 'tiny'}" in out.stdout
    store = ScenarioStore(tmp_path / "tiny")
    assert len(store) > 0 and store.verify() == []


def test_alignment_presets_and_their_egos() -> None:
    # data=alignment logs with the release's DESPOT ego (GAMMA as its model, the release's tree sizes);
    # data=alignment_gamma is the same dataset with the GAMMA ego; the 10 Hz variant keeps the GAMMA ego.
    def data(*overrides: str) -> GenerateConfig:
        with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
            cfg = compose("generate", overrides=list(overrides))
        return GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True))

    despot = data("data=alignment")
    assert despot.collect.ego_policy == "despot_gamma" and despot.name == "alignment"
    planner = despot.collect.ego_planner["planner"]
    assert (planner["name"], planner["search_depth"], planner["max_trials"], planner["node_cap"],
            planner["rollout_exo"]) == ("despot", 12, 20, 400, "hold_prediction")
    assert despot.collect.ego_planner["model"] == {"name": "gamma", "substeps": 1}
    for gamma in (data("data=alignment_gamma"), data("data=alignment_10hz"), data("data=alignment", "logging=gamma")):
        assert gamma.collect.ego_policy == "gamma" and gamma.collect.ego_planner is None
        assert gamma.maps == despot.maps
    assert data("data=alignment_gamma").name == "alignment_gamma"
    assert data("data=demo").collect.ego_policy == "gamma"  # the demo store keeps the cheap ego


def test_a_despot_ego_store_has_the_same_bytes_in_process_local_and_ray(tmp_path: Path,
                                                                       ray_cluster) -> None:  # noqa: F811
    # The planner-driven logging policy draws from (episode seed, frame) generators and charges a
    # virtual clock: its store is a pure function of the config, like the GAMMA ego's. Two short
    # episodes on the 4-way in two shards, the release's tree sizes of logging=despot_gamma.
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("generate", overrides=["data=tiny", "logging=despot_gamma", "data.num_episodes=2",
                                             "data.episodes_per_shard=1", "data.episode_s=16.0",
                                             "data.maps=[builtin_4way]"])
    gen = GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True))
    generate(gen, tmp_path / "inline", progress=False)
    want = digest(tmp_path / "inline")
    assert any(k.endswith("tracks.parquet") for k in want)
    for kind in ("local", "ray"):
        with make_executor(kind, 2) as ex:
            generate(gen, tmp_path / kind, ex, progress=False)
        assert digest(tmp_path / kind) == want, kind
