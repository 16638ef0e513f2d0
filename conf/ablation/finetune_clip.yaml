defaults: [base_ablation, _self_]
name: finetune_clip
finetune_encoder: true   # CLIP unfrozen, trained end to end
