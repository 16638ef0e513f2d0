defaults: [{/schema/ablation@_here_: base}, _self_]
name: dfp
fusion: dfp   # text and vision tokens pooled separately (DFP-OTTER)
