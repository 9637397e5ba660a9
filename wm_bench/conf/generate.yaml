# python generate.py [data=tiny|demo|alignment|alignment_10hz] [logging=gamma|despot_gamma] [exec=local|ray] [exec.workers=N]
#                    [data_root=DIR] [store=DIR] [max_shards=N]
# Writes a scenario store (default data/<data.name>) and prints where it went. A killed run is
# continued by running the same command again.
defaults:
  - data: demo
  - optional logging: null   # logging=despot_gamma | gamma: the ego's policy (default: the data preset's)
  - exec: local
  - _self_

data_root: data
store: ${data_root}/${data.name}
max_shards: null     # run at most this many missing shards now (the rest on a later call)
progress: true
