# Keyword arguments of pytorch_lightning.Trainer. Several GPUs: trainer.accelerator=gpu
# trainer.devices=4 trainer.strategy=ddp (learned models; fitted and analytic ones use one device).
accelerator: auto
devices: 1
strategy: auto
precision: 32-true
max_epochs: 100
min_epochs: null
gradient_clip_val: null
limit_train_batches: null    # a fraction or a batch count per epoch (null: all)
limit_val_batches: null
check_val_every_n_epoch: 1
log_every_n_steps: 50
num_sanity_val_steps: 2
deterministic: false
enable_model_summary: true
