# A small CPU run: GG-CNN at 300 px with a 50-batch epoch budget (a few minutes per epoch on 2 cores).
#   qfaap train-model --config configs/train/cpu_small.yaml --root PATH/TO/CORNELL
# For a first try without any dataset, write toy scenes in the Cornell layout:
#   python -c "from qfaap.data.synthetic import write_toy_cornell; write_toy_cornell('toy', 200)"
#   qfaap train-model --config configs/train/cpu_small.yaml --root toy --input-size 48
dataset: cornell
model: ggcnn
modality: rgb
epochs: 10
batch_size: 8
batches_per_epoch: 50
lr: 0.001
augment: true
split_mode: image
num_workers: 2
device: cpu
checkpoint_every: 25
max_eval_samples: 100
