# The authors' released loss, for re-scoring their patches (reference-notes §3.1): detached variance,
# full-map mean, zero-filled minimum, 0.1*L_d and 0.5*max(TV, 0.1). Everything else as the paper.
variant: reference
quality_norm: minmax
epochs: 50
batch_size: 8
lr: 0.03
lr_milestones: [30, 40]
