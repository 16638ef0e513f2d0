# Encoder pretraining: python -m otter_exp.pretrain_encoder [size=tiny|small|base] [key=value ...]
# A separate config tree from conf/config.yaml: it builds the encoder the main pipeline loads.
defaults:
  - size: small
  - _self_
  - override hydra/job_logging: none  # no pretrain_encoder.log in the working directory

corpus:
  path: ${oc.select:size.corpus_path,data_cache/pretrain/train}  # rendered here first if missing
  n: 100000
  seed: ${oc.select:size.corpus_seed,0}  # a size may train on another draw of the world (small-conv-words2)
  workers: 2
  image_size: ${oc.select:size.image_size,96}  # a size may take larger images (small-128)

train:
  p_single: 0.7  # share of single-object captions (multi-positive)
  p_focus: 0.75  # share of those naming the object the twin changed (its hard negative is in the batch)
  level_p: [0.55, 0.25, 0.05, 0.15]  # single-object levels: color+shape, shape, color, size+color+shape
  p_crop: 0.3  # share of twin pairs zoomed on one object (40-72 px square resized to 96 px)
  threads: 1  # one thread: with the 2 cores shared, 2 OpenMP threads ran 5x slower
  seed: ${oc.select:size.corpus_seed,0}  # a size may train on another draw of the world (small-conv-words2)
  log_every: 20
  # none | shipped | a safetensors path | another embedded model (its shipped weights, position
  # embeddings interpolated): fine-tune an encoder instead of training from scratch
  init: ${oc.select:size.init,none}
  min_lr_ratio: 0.02
  grad_clip: 1.0
  warmup_steps: 50
  # The dense objective (docs/encoder.md, "Dense alignment"): each patch of the readout against the
  # entity texts covering it, and Eq. 4's softmax mass of entity texts and instruction tokens on
  # their patches. Needs a corpus of version 2 (containers, drawer, gripper segmented).
  dense: true
  readout: attn  # the readout the dense objective trains: X_attn, the paper's (ClearCLIP)
  dense_weight: 1.0
  mass_weight: 1.0
  token_weight: 1.0
  # within the token term, the weight of the shape-word / EOT queries whose object has a same-colour
  # object in view (only shape tells them apart; the policy's hardest layouts): 1 = all alike
  twin_weight: ${oc.select:size.twin_weight,1.0}
  background_weight: 0.25
  # Position below patch size (issue 17 item 3): each patch's linear read of the offset to the centroid of
  # the object / container covering it, and Eq. 4's softmax-weighted patch centre of the instruction's
  # shape word, EOT and container word against the named entity's centroid (docs/encoder.md).
  offset_weight: ${oc.select:size.offset_weight,0.0}
  centre_weight: ${oc.select:size.centre_weight,0.0}
  # Shape classes of the shape term: text ("the cube", ...), prototype (learned vectors) or linear (a
  # linear head on each object's pooled patch feature, plus the text term; train.object_shape_loss)
  shape_classes: ${oc.select:size.shape_classes,text}
  shape_weight: ${oc.select:size.shape_weight,1.0}  # the shape term (text + linear when shape_classes=linear)
  word_shape_weight: ${oc.select:size.word_shape_weight,0.0}  # shape word + EOT through the linear shape head
  # Repainted copies per batch (every object in an off-catalog hue, pretrain/recolour.py) and the weight
  # of the shape term on them: shape that colour cannot answer (docs/encoder.md, "Repainted objects")
  recolour_images: ${oc.select:size.recolour_images,0}
  recolour_weight: ${oc.select:size.recolour_weight,1.0}

eval_root: data_cache/pretrain/eval  # held-out point / probe renders (fixed seeds 1, 2)
run_dir: data_cache/pretrain/runs/${size.name}
ship: true  # copy the weights into otter_exp/assets and record their sha256
evaluate: true  # write otter_exp/assets/metrics/<model>.json|md
reship: false  # true: ship + evaluate the finished run in run_dir again, without training

hydra:
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
