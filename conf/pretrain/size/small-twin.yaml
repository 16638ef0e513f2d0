# otter-emb-small-shape's recipe (fine-tuned from the shipped small, linear shape term) with the token
# term's same-colour queries weighted 4x (train.twin_weight): the shape word and EOT of an instruction
# whose object has a same-colour object in view, where Eq. 4 can only select by shape (issue 17;
# results/encoder_twin_weight). Its control is small-shape at the same clock.
defaults: [small-shape, _self_]
name: small-twin
twin_weight: 4.0
