# DS-PnP analog: pick-and-place demos on the 10 robot-seen tasks.
defaults: [{/schema/data@_here_: base}, _self_]
name: pnp
mixture:
  - {suite: pnp_train, episodes: 400}  # 200 until 2026-12-20: the policy is data-bound (conf/train/cpu.yaml)
# DART recovery data (data.expert_rollout.DartNoise): the executed expert actions are perturbed by an offset
# of per-episode scale U(0, 2 cm), the labels are the expert's corrections. Measured on the main job
# with the densely aligned emb_small over seeds 0 and 1 (results/main_job): 47.5% / 32% success train
# / unseen with it, 30% / 21% without.
dart_noise: 0.02
