defaults: [{/schema/ablation@_here_: base}, _self_]
name: no_fl
use_fl: false   # OTTER w.o. f'_l
