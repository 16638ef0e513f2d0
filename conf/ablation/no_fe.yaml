defaults: [base_ablation, _self_]
name: no_fe
use_fe: false   # OTTER w.o. f_e
