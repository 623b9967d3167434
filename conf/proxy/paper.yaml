# Proxy pre-training task (paper: "A Proxy Task for Pre-Training the Policy Network").
steps: 3000            # minibatches (one query class each); chosen with experiment/pretrained's entropy bonus (README), alone within noise of 1500
batch_size: 16         # proxy maps per minibatch, drawn fresh every step
lr: 3.0e-3             # Adam
pos_weight: 1.0        # BCE weight of positive poses (the paper: plain BCE)
classes: [furniture, targets]   # classes placed in proxy maps; unseen targets never are
eval_batches: 8        # held-out proxy minibatches for AUC / precision / recall
progress: true
