# GPU training: `python train.py model=hivt64 trainer=gpu` (every visible GPU, DDP, bf16 mixed precision).
# bf16-mixed keeps fp32 master weights, so the checkpoint is the same fp32 file a CPU run writes and
# predicts on either device (`load_predictor(path, map_location="cpu" | "cuda")`). One GPU:
# trainer.devices=1 trainer.strategy=auto. Fitted and analytic models still use one device
# (wm_bench/models/training.py). Without a GPU, the same DDP code path runs on CPU processes over gloo:
# trainer.accelerator=cpu trainer.devices=2 trainer.strategy=ddp (docs/models.md).
defaults:
  - default
  - _self_
accelerator: gpu
devices: -1
strategy: ddp
precision: bf16-mixed
