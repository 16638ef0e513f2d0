# Alias of ablation=otter (its name before issue 14): the same config, so the same run directory.
defaults: [{/schema/ablation@_here_: base}, _self_]
name: otter
fusion: otter
