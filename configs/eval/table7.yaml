# Table VII / Fig. 8: PQGD iterations N = 1..10.
pqgd_iters: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
mask_shape: square
noise: true
