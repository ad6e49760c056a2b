# Tables I-VI: AQP and AQP&PQGD (N=1) on the held-out 10 % (image-wise split, seed 123), squares of
# random scale 0.1-1 from placement seed 0, plus the uniform-noise control rows.
# Usage: qfaap eval --config configs/eval/paper.yaml --checkpoint MODEL.pt --patch RUN_OR_PNG --dataset cornell --root DATA
pqgd_iters: [1]
pqgd_step: 0.008
pqgd_eps: 0.03137254901960784   # 8/255
mask_shape: square
scale_min: 0.1
scale_max: 1.0
noise: true
split: val
# dataset, root and the split (image-wise 90/10, seed 123 in the paper) default to the
# checkpoint's own training config, so the patch is scored on the model's held-out images.
seed: 0
batch_size: 8
