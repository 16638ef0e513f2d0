# otter-emb-small fine-tuned with the position terms of the dense objective (issue 17 item 3): each patch
# also stores the offset to its object's centroid, and Eq. 4's attention centre of the instruction's object
# and container words is trained onto the named entity's centroid (docs/encoder.md "Position below patch size").
defaults: [{/schema/encoder@_here_: base}, _self_]
name: emb_small_pos
kind: embedded
model: otter-emb-small-pos
pretrained: shipped  # the safetensors shipped in otter_exp/assets, checksum-verified
readout: attn
image_size: 96
feature_dim: 96
