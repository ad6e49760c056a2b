# The paper's AQP optimisation (Section IV-A): 50 epochs, batch 8, Adam (AMSGrad) lr 0.03,
# x0.1 at epochs 30 and 40, random scale 0.1-1 at random positions, alpha/beta/gamma 0.1/0.1/0.5,
# quality min-max normalised per image (as the reference code), 1 PQGD iteration for validation.
# Usage: qfaap optimize-aqp --config configs/aqp/paper.yaml --checkpoint MODEL.pt --dataset cornell --root DATA
epochs: 50
batch_size: 8
lr: 0.03
lr_milestones: [30, 40]
lr_gamma: 0.1
variant: paper
quality_norm: minmax
alpha: 0.1
beta: 0.1
gamma: 0.5
scale_min: 0.1
scale_max: 1.0
placement: square
ring_weight: 0.0
pqgd_iters: 1
pqgd_step: 0.008
pqgd_eps: 0.03137254901960784   # 8/255
augment: true
# dataset, root and the split (image-wise 90/10, seed 123 in the paper) default to the
# checkpoint's own training config, so the patch is scored on the model's held-out images.
val_seed: 0
best_metric: q_acc
