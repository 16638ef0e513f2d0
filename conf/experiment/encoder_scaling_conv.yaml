# @package _global_
# Encoder scaling (paper Figure 5) on the conv-stem encoders trained with the default's recipe, at the
# main job's own budget (400 demos, 3000 steps; the root default): emb_tiny_conv (534k images) against
# emb_small_conv (the default; results/encoder_scaling_conv measured its weights at 793k images, before
# the fresh corpus draw of 2026-12-22 11:00). Base has no conv-stem point: at ~15 images/s on one core it would
# see under a tenth of small's images in the ~90 minutes a size gets (results/encoder_scaling_conv).
#   python -m otter_exp -m +experiment=encoder_scaling_conv eval.episodes_per_task=8
# Curve: python -m analysis.scaling runs/sweeps/encoder_scaling_conv --metric success
out_root: runs/sweeps/encoder_scaling_conv
hydra:
  sweeper:
    params:
      variant: otter
      encoder: emb_tiny_conv,emb_small_conv
      seed: 0,1,2
