# GR-ConvNet (the paper's robot-experiment model), RGB, 224 px, 32 channels, trained on the simulator's
# clutter scenes of training objects. A CPU budget: 25 epochs x 100 batches of 8 (2,500 Adam steps, lr 1e-3
# fixed as the paper), about 2 hours on 2 idle cores. scripts/train_grconvnet.sh has the whole chain.
# On a GPU, drop batches_per_epoch and raise epochs to 50 for the paper's full schedule.
dataset: ocid
model: grconvnet
modality: rgb
input_size: 224
channel_size: 32
dropout: 0.1            # the reference training script's default (--use-dropout 1 --dropout-prob 0.1)
loss: smooth_l1
epochs: 25
batch_size: 8
batches_per_epoch: 100
lr: 0.001
augment: true
split_mode: image
split_ratio: 0.9
split_seed: 123
seed: 0
num_workers: 1
checkpoint_every: 25
max_eval_samples: 80    # the held-out 10 % of 800 scenes; selection only (the card leads with a novel-object test set)
