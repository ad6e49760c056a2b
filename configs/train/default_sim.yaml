# The shipped GG-CNN (qfaap/shipped/assets/ggcnn/): GG-CNN, RGB, trained on the simulator's clutter scenes.
# A CPU budget: 20 epochs of 60 batches of 8 (about an hour on 2 cores). See scripts/train_ggcnn.sh.
dataset: ocid
model: ggcnn
modality: rgb
input_size: 216
epochs: 20
batch_size: 8
batches_per_epoch: 60
lr: 0.001
augment: true
split_mode: image
num_workers: 1
checkpoint_every: 30
max_eval_samples: 40
