"""Pretraining of the embedded CLIP-style encoder on a captioned synthetic corpus (issue 7).

Modules: ``vocab`` (word-level tokenizer), ``captions`` (caption grammar and positive matching),
``corpus`` (renders the corpus), ``data`` (batches of images and captions), ``loss`` (multi-positive
contrastive loss), ``train`` (the loop), ``readout`` (patch features), ``evaluate`` (metrics),
``weights`` (shipped safetensors and their checksums).
"""
