# A few minutes on a CPU: a budget of batches per epoch and a capped validation set.
epochs: 5
batch_size: 4
batches_per_epoch: 20
lr_milestones: [3, 4]
val_limit: 16
val_batch_size: 4
device: cpu
channels_last: true
