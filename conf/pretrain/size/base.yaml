# patch 8, width 192, 6 layers: about 5x the small model's FLOPs per image (0.877 vs 0.166 GFLOPs).
# Sized for the 2 shared cores: a 25-step probe ran at 20.8 images/s (one thread, load 1.7); 540
# steps x 128 (69k images, 0.69 epochs) were planned for ~65 min at the ~18 images/s expected under
# load. The shipped run took 58 min (19.8 images/s) and its step-scheduled cosine ran to the end;
# max_minutes is only the cap (the clock takes the schedule over if the machine is slower).
name: base
model: otter-emb-base
steps: 540
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 72
