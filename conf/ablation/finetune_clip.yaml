defaults: [{/schema/ablation@_here_: base}, _self_]
name: finetune_clip
finetune_encoder: true   # CLIP unfrozen, trained end to end
