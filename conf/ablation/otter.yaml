defaults: [{/schema/ablation@_here_: base}, _self_]
name: otter   # the full model: Eq. 4's text-aware extraction, f'_l and f_e, frozen CLIP
fusion: otter
