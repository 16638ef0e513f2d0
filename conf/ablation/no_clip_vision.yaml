defaults: [{/schema/ablation@_here_: base}, _self_]
name: no_clip_vision
vision: scratch_vit   # trained from scratch: ViT-Ti/16 at half its layers beside a real CLIP; beside an
                      # embedded stand-in its patch and width at half its layers (encoders.scratch_vit_dims)
