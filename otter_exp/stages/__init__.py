"""The pipeline's stages, one module per kind: data (collect, cache), train (pretrain, train) and
evaluate (eval, results). ``otter_exp.pipeline`` wires them; each takes the composed config, the
run's ``runtime.status.Products`` and the parts ``otter_exp.factories`` builds."""
