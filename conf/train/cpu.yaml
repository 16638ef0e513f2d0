# CPU-sized budget for the default run (2 cores). With the narrow default policy a step at batch 64 takes
# ~0.13 s on the machine's two threads (`workers`, runtime/cores.py), so 3000 steps take ~7 min (402 s
# measured); collection of the 400 demos (120 s), the emb cache (88 s) and evaluation (80 s) share the
# rest of the 15 minutes. 3000 steps over 400 demos are the 10 epochs of the earlier 1500 over 200:
# 58.8% / 60.7% train / unseen against 52.5% / 53.6% at seed 0 (results/policy_budget).
# Two deviations from the paper's recipe (Table 5), both measured here (docs/architecture.md):
# - lr 1e-3 instead of 3e-4: within a CPU budget of a few thousand steps the policy underfits its own
#   demos, and the higher rate reached a lower loss at every step count tried;
# - no image augmentation: random crops shift a static camera's view by up to ~10% of the image (several
#   cm on the table) and a hue shift of 0.1 turns one catalog color into its neighbour, removing the
#   position and color cues a 200-demo policy has to learn from (the narrow policy with augmentation:
#   loss 0.138, 0/30; without: 0.124, 1/30, both 2500 steps). `train.augment=true` restores it.
defaults: [{/schema/train@_here_: base}, _self_]
name: cpu
steps: 3000
batch_size: 64
lr: 1.0e-3
warmup_steps: 100
augment: false
cache_views: 1
# The frozen encoder encodes the feature cache in bf16 where the device has it in hardware (this
# machine's AVX512-BF16: the cache stage ~1.7-2x faster; features within ~0.7% of float32's, and the
# live float32 features at evaluation differ from them by no more), else in float32.
cache_precision: auto
log_every: 50
ckpt_every: 500
pretrain_episodes: 200  # OTTER-Pre: 200 demos of the 1000-demo pretraining mixture at CPU scale
