defaults: [{/schema/ablation@_here_: base}, _self_]
name: none
fusion: otter
