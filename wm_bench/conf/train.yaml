# python train.py [model=cv|ca|knn|sknn|lstm|slstm|slstm_features|hivt64|hivt128|lanegcn|custom] [store=DIR]
#                 [trainer.max_epochs=N] [trainer=gpu] [trainer.accelerator=gpu trainer.devices=4 trainer.strategy=ddp]
#                 [data_root=DIR] [resume=true|PATH] [seed=N]
# Trains (or, for CV/CA, just checkpoints) one model on the store's train split, validating on its
# val split, and writes outputs/train/<model>/<timestamp>/ (checkpoints/best.ckpt + last.ckpt, csv/,
# tensorboard/, train_summary.json). Later commands find it with ckpt=auto. With the default store
# and none built yet, the demo store is built first.
defaults:
  - model: cv
  - trainer: default
  - _self_

data_root: data
store: ${data_root}/demo     # the demo store is built on first use; any other store must exist
seed: 0
torch_threads: 1            # intra-op threads of this process (null: torch's default)
obs_len: null                # history frames (null: the store's)
fut_len: null                # future frames (null: the store's); a model refuses other horizons
splits: {train: train, val: val}
val_mode: eval_focal         # validate on the focal agent (as the paper) | eval_all
num_modes_eval: 6            # K of the logged val/minADE@K, val/minFDE@K, val/MR@K
monitor: val/minFDE@6        # best checkpoint and early stopping (learned models)
early_stopping: {patience: 10, min_delta: 0.0}
loader:
  batch_size: ${oc.select:model.batch_size,64}
  num_workers: 0
  sampler: auto              # grouped | two_level | auto: two_level beyond 64 shards (data/datamodule.py)
  shuffle_window: 16         # grouped: scenarios whose samples are shuffled together
  cache_size: 32             # grouped: scenarios kept extracted
  group_shards: 4            # two_level: shards mixed at any point of an epoch
  prefetch_batches: 16       # with workers: batches each may have ready ahead (data/datamodule.py)
  pin_memory: false
progress: tqdm               # tqdm | rich | none
resume: false                # true: this run folder's last.ckpt, else the newest run of the model; or a path
checkpoint_every_steps: null # also write last.ckpt every N training steps (a long epoch then resumes mid-way)
runs_root: outputs/train

hydra:
  run:
    dir: ${runs_root}/${wm_run_name:${model.name},${oc.select:model._target_,''}}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
