defaults: [{/schema/ablation@_here_: base}, _self_]
name: no_fe
use_fe: false   # OTTER w.o. f_e
