# Open-X analog: more tasks and objects (pretrain_mix: 58 seen-only tasks of all four primitives) and a
# second embodiment: "mixed" lets each task use its own; 22 of the 58 pretrain_mix tasks use the "alt"
# camera placement. Robot-unseen attributes stay out (data.mixtures checks it before collecting).
defaults: [{/schema/data@_here_: base}, _self_]
name: pretrain
mixture:
  - {suite: pretrain_mix, episodes: 1000}
embodiment: mixed
