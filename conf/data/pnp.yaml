# DS-PnP analog: pick-and-place demos on the 10 robot-seen tasks.
defaults: [{/schema/data@_here_: base}, _self_]
name: pnp
mixture:
  - {suite: pnp_train, episodes: 200}
# DART recovery data (data.collect.DartNoise): the executed expert actions are perturbed by an offset
# of per-episode scale U(0, 2 cm), the labels are the expert's corrections. Measured on the main job
# with the densely aligned emb_small (one seed, results/main_job): 55% / 36% success train / unseen
# with it, 35% / 21% without; the first grasp 2.8 cm from the target instead of 4.5 cm.
dart_noise: 0.02
