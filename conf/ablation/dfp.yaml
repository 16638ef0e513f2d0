defaults: [base_ablation, _self_]
name: dfp
fusion: dfp   # text and vision tokens pooled separately (DFP-OTTER)
