# Fast proxy pre-training whose checkpoints fine-tune like proxy=paper's (opt-in: proxy=fast_transfer):
# proxy=fast (same task, maps, steps and cost) with AdamW's decoupled weight decay, which keeps the
# weights small (proxy=fast's are sharper), and an exponential moving average of the weights saved
# instead of the last ones. Chosen by episodes to 0.9 when fine-tuned (+experiment=pretrained) over
# many checkpoints, checked on checkpoint seeds never used to choose it (docs/pretraining.md).
defaults:
  - fast
  - _self_
weight_decay: 0.1
ema: 0.99
