# size=small-conv-scratch's weights fine-tuned with the shape asked for hard: the linear shape head next to
# the text-classed term (shape_classes: linear) at five times the weight. Why: trained on shape alone the
# conv-stem tower learns it about as fast per object as a CNN on crops (results/encoder_shape_supervised),
# while the shipped recipe leaves its shape term near chance. Its control is size=small-scratch-shape.
name: small-conv-shape
model: otter-emb-small-conv
init: data_cache/pretrain/runs/small-conv-scratch/otter-emb-small-conv.safetensors
shape_classes: linear
shape_weight: 5.0
steps: 8000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 35
