# DS-PnP analog: pick-and-place demos on the 10 robot-seen tasks.
defaults: [{/schema/data@_here_: base}, _self_]
name: pnp
mixture:
  - {suite: pnp_train, episodes: 400}  # 200 until 2026-12-20: the policy is data-bound (conf/train/cpu.yaml)
# DART recovery data (data.expert_rollout.DartNoise): the executed expert actions are perturbed by an offset
# of per-episode scale U(0, s), the labels are the expert's corrections. Measured on the main job with the
# densely aligned emb_small: s = 0.02 over seeds 0 and 1 (200 demos x 1500 steps, results/main_job) 47.5% /
# 32% success train / unseen, without DART 30% / 21%; at 400 x 3000 over seeds 0-2 (results/main_job_400x3000)
# s = 0.04 65.4% / 58.3% against 0.02's 60.4% / 58.3% (train higher at every seed). At 0.06 the expert
# fails a whole episode's 5 attempts (collection stops), so 0.04 is the largest scale it carries.
dart_noise: 0.04  # 0.02 until 2026-12-21 (the CPU tables keep 0.02: conf/experiment/single_primitive.yaml)
