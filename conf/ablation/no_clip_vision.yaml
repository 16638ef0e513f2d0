defaults: [{/schema/ablation@_here_: base}, _self_]
name: no_clip_vision
vision: scratch_vit   # ViT-Ti/16-style, half the layers, trained from scratch
