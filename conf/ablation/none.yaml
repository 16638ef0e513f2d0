defaults: [base_ablation, _self_]
name: none
fusion: otter
