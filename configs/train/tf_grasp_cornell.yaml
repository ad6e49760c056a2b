# TF-Grasp on Cornell: the paper's training setup (Section IV-A).
#   qfaap train-model --config configs/train/tf_grasp_cornell.yaml --root PATH/TO/CORNELL
# Adam at a fixed lr 1e-3, batch 8, 50 epochs, image-wise 90/10 split (seed 123),
# random zoom + rotation.
dataset: cornell
model: tf_grasp
modality: rgb
input_size: 224
loss: smooth_l1          # the reference trained TF-Grasp with mse
epochs: 50
batch_size: 8
batches_per_epoch: null     # one pass over the training split; the reference used 1000
lr: 0.001
augment: true
split_mode: image
split_ratio: 0.9
split_seed: 123
seed: 0
num_workers: 4
checkpoint_every: 500
