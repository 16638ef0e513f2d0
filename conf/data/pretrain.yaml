# Open-X analog: more tasks and objects, a second embodiment. Robot-unseen attributes stay out.
defaults: [{/schema/data@_here_: base}, _self_]
name: pretrain
mixture:
  - {suite: pretrain_mix, episodes: 1000}
embodiment: mixed
