# The patch pasted inside hand silhouettes touching the object (the policy's case) instead of squares.
mask_shape: hand
pqgd_iters: [1, 5]
noise: true
