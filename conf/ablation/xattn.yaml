defaults: [{/schema/ablation@_here_: base}, _self_]
name: xattn
fusion: xattn   # learned cross-attention between f_l and f_v instead of Eq. 4
