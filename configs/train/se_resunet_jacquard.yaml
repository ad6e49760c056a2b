# SE-ResUNet on Jacquard: the paper's training setup (Section IV-A).
#   qfaap train-model --config configs/train/se_resunet_jacquard.yaml --root PATH/TO/JACQUARD
# Adam at a fixed lr 1e-3, batch 8, 50 epochs, image-wise 90/10 split (seed 123),
# random zoom + rotation off on Jacquard (as the paper).
dataset: jacquard
model: se_resunet
modality: rgb
input_size: 224
dropout: 0.1            # the reference training script's default (--use-dropout 1 --dropout-prob 0.1)
loss: smooth_l1
epochs: 50
batch_size: 8
batches_per_epoch: null     # one pass over the training split; the reference used 1000
lr: 0.001
augment: false
split_mode: image
split_ratio: 0.9
split_seed: 123
seed: 0
num_workers: 4
checkpoint_every: 500
