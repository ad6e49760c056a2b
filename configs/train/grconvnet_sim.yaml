# GR-ConvNet (the paper's robot-experiment model), RGB, 224 px, 32 channels, trained on the simulator's
# clutter scenes of training objects. A CPU budget: 20 epochs x 100 batches of 8 (2,000 Adam steps, lr 1e-3
# as the paper for 11 epochs, then 1e-4: held-out O-ACC sat at 0.45-0.56 from epoch 2 to 11 at the fixed
# rate, the misses mostly angle and width): about 4.5 hours on 2 idle cores of this project's machine (7-8 s per step measured here; 2.5-3 s
# on a faster CPU of the same kind). scripts/train_grconvnet.sh has the whole chain.
# On a GPU, drop batches_per_epoch and raise epochs to 50 for the paper's full schedule.
dataset: ocid
model: grconvnet
modality: rgb
input_size: 224
channel_size: 32
dropout: 0.1            # the reference training script's default (--use-dropout 1 --dropout-prob 0.1)
loss: smooth_l1
epochs: 20
batch_size: 8
batches_per_epoch: 100
lr: 0.001
lr_milestones: [11]     # beyond the paper (fixed 1e-3); added when the run was resumed at epoch 12
lr_gamma: 0.1
augment: true
split_mode: image
split_ratio: 0.9
split_seed: 123
seed: 0
num_workers: 1
checkpoint_every: 25
max_eval_samples: 80    # the held-out 10 % of 800 scenes; selection only (the card leads with a novel-object test set)
