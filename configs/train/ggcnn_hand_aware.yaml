# The hand-aware GG-CNN: the shipped GG-CNN fine-tuned on clutter scenes where, in half of them, the synthetic
# hand rests on or beside an object, and neither the hand nor what it touches carries a grasp rectangle
# (qfaap make-dataset --hands 0.5). So the network itself is taught that a hand and what it holds are not grasps.
# Start it from the shipped weights: qfaap train-model --config configs/train/ggcnn_hand_aware.yaml
#   --init qfaap/shipped/assets/ggcnn/model.pt --root data/sim/clutter_hands. A CPU budget: 10 epochs of 60 batches of 8.
dataset: ocid
model: ggcnn
modality: rgb
input_size: 216
epochs: 10
batch_size: 8
batches_per_epoch: 60
lr: 0.0005              # half the training rate: a fine-tune from trained weights
augment: true
split_mode: image
num_workers: 1
checkpoint_every: 30
max_eval_samples: 40
