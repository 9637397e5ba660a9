"""Store commands: ``python -m wm_bench.data verify <store>``, ``... info <store>``, and
``... import-interaction <store> --map MAP.osm --tracks FILE.csv [FILE.csv] [--origin LAT LON]``
(an INTERACTION-format recording and its Lanelet2 map into a store)."""

from __future__ import annotations

import argparse
import sys

from wm_bench.errors import WMBenchError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m wm_bench.data", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    for name, help_ in (("verify", "check every file against the manifest and decode every shard"),
                        ("info", "print what a store holds")):
        p = sub.add_parser(name, help=help_)
        p.add_argument("store")
    p = sub.add_parser("import-interaction", help="an INTERACTION-format recording and its Lanelet2 map into a store")
    p.add_argument("store")
    p.add_argument("--map", required=True, help="the recording's Lanelet2 .osm map")
    p.add_argument("--tracks", nargs="+", required=True, help="its vehicle_tracks / pedestrian_tracks CSV files")
    p.add_argument("--origin", nargs=2, type=float, default=(0.0, 0.0), metavar=("LAT", "LON"),
                   help="projection origin of the map (INTERACTION maps: 0 0)")
    p.add_argument("--obs-len", type=int, default=10)
    p.add_argument("--ego", default=None, help="track id of the ego (v<id> / p<id>; default: the longest vehicle)")
    p.add_argument("--split", default="val")
    args = parser.parse_args(argv)
    from wm_bench.data.store import ScenarioStore

    if args.cmd == "import-interaction":
        from wm_bench.data.importers.interaction import import_interaction

        try:
            s = import_interaction(args.tracks, args.map, args.store, tuple(args.origin), args.obs_len, args.ego,
                                   args.split)
        except (WMBenchError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        print(f"imported {s.scenario_id}: {len(s.track_ids)} tracks, {s.x.shape[1]} frames at {s.frame_dt} s "
              f"into {args.store}")
        return 0

    try:
        store = ScenarioStore(args.store)
    except WMBenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.cmd == "info":
        print(store_summary(store))
        return 0
    problems = store.verify()
    for p in problems:
        print(f"FAIL {p}")
    n_files = sum(len(e["files"]) for sec in ("shards", "maps") for e in store.manifest[sec].values())
    print(f"{'ok' if not problems else 'corrupt'}: {args.store}: {n_files} files, {len(store)} scenarios, "
          f"{len(problems)} problems")
    return 0 if not problems else 1


def store_summary(store) -> str:
    """A few lines describing a store: scenarios per split and source, maps with lane counts."""
    lines = [f"store {store.root}: {len(store)} scenarios in {len(store.shard_names())} shards"]
    for split in store.splits():
        lines.append(f"  split {split}: {len(store.scenario_ids(split))} scenarios")
    for map_id in store.map_ids():
        e = store.manifest["maps"][map_id]
        lines.append(f"  map {map_id}: {e['num_lanes']} lanes ({e['source']})")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
