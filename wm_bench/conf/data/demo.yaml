# The embedded default: about 1,000 scenarios on the built-in maps (no external files needed).
name: demo
maps: [builtin_4way, builtin_roundabout, builtin_straight]   # built-in names, .net.xml / av2 .json / Lanelet2 .osm
                                                             # paths, or names in map_dirs
map_dirs: [../shared/realdata/summit_maps]   # relative: to the working directory, then the repo
map_origins: null        # Lanelet2 maps: {<file stem>: [lat, lon]}, the origin their x/y are projected about
seed: 0
num_episodes: 680         # ~1.5 windows per 60 s episode here: the ego soon leaves the small built-in maps
episodes_per_shard: 20
episode_s: 60.0          # sim seconds per episode
warmup_s: 0.0            # sim seconds before the first recorded frame
frame_dt: 0.3            # seconds between frames: a whole number of simulator steps (1/30 s)
obs_len: 20              # observed frames of a window; the rest (window.length - obs_len) is future
window:
  kind: greedy           # greedy: best non-overlapping windows | release: one per episode
  length: 50
  min_separation: null   # greedy: null = window length (windows share no frame)
  max_windows: null      # greedy: per episode
  num_candidates: 50     # release
  max_start: 150         # release
  min_frames: 60         # release
observe_radius: 50.0     # the ego's observed set: the observe_max nearest within observe_radius m
observe_max: 20
ego_policy: gamma
checkpoint_every: 10     # frames between snapshots of the first pass (wm_bench/closedloop/collection/collect.py)
splits: {train: 0.8, val: 0.1, test: 0.1}
sim: {}                  # overrides of conf/sim parameters, e.g. {num_cars: 10}
