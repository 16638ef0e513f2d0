defaults: [{/schema/ablation@_here_: base}, _self_]
name: dfp_cls
fusion: dfp_cls   # CLIP's CLS token instead of the extraction
